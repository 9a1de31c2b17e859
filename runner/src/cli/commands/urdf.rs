//! `softtrack urdf`: the experiment's robot as URDF.

use super::{Failed, Outcome, load};
use crate::cli::args::UrdfArgs;
use crate::running::exit::Exit;

pub(crate) fn run(args: UrdfArgs) -> Outcome {
    let plan = load(&args.experiment)?;
    let robot = &plan.cases[0].robot;
    // A protocol's cases may each drive another robot; one description holds one.
    if let Some(other) = plan.cases.iter().find(|c| c.robot.iter().map(|j| &j.name).ne(robot.iter().map(|j| &j.name))) {
        return Err(Failed::new(
            Exit::Config,
            format!(
                "{}: case {} declares other joints than case {}: a URDF describes one robot",
                args.experiment.experiment.as_ref().expect("clap requires it").display(),
                other.name,
                plan.cases[0].name
            ),
        ));
    }
    print!("{}", crate::records::urdf::urdf(&plan.name, robot));
    Ok(Exit::Success)
}
