//! `softtrack gains`: the gains and poles of a design, or of an experiment's joints.

use super::{Failed, OrExit, Outcome};
use crate::analysis::gains::{Design, describe, describe_plan, parse_poles};
use crate::cli::args::GainsArgs;
use crate::running::exit::Exit;

pub(crate) fn run(args: GainsArgs) -> Outcome {
    if let Some(path) = &args.experiment {
        let plan = crate::experiment::config::load(path, &args.set).or_exit(Exit::Config)?;
        print!("{}", describe_plan(&plan).map_err(|e| Failed::new(Exit::Config, e))?);
        return Ok(Exit::Success);
    }
    let (Some(gamma0), Some(gamma1), Some(gamma2)) = (args.gamma0, args.gamma1, args.gamma2) else {
        unreachable!("clap requires gamma0..2 without an experiment");
    };
    let model = softtrack_plant::JointModel { gamma0, gamma1, gamma2, min_rad: 0.0, max_rad: 0.0 };
    let design = match (&args.poles, args.xi, args.wn) {
        (Some(p), _, _) => Design::Poles(parse_poles(p).or_exit(Exit::Config)?),
        (None, Some(xi), Some(wn)) => Design::XiWn { xi, wn },
        _ => return Err(Failed::new(Exit::Config, "give --xi and --wn, or --poles")),
    };
    print!("{}", describe(&model, &design, args.rate_hz).or_exit(Exit::Config)?);
    Ok(Exit::Success)
}
