//! `softtrack urdf`: the experiment's robot as URDF.

use super::{OrExit, Outcome, load};
use crate::cli::args::UrdfArgs;
use crate::running::exit::Exit;

pub(crate) fn run(args: UrdfArgs) -> Outcome {
    let plan = load(&args.experiment)?;
    print!("{}", crate::records::urdf::of_plan(&plan).or_exit(Exit::Config)?);
    Ok(Exit::Success)
}
