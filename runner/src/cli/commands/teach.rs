//! `softtrack teach`: a demonstration recorded from the rig, pumps off and valves vented.

use super::{Failed, Outcome, catch_interrupts, load};
use crate::cli::args::TeachArgs;
use crate::running::exit::Exit;
use crate::running::teach::TeachError;

pub(crate) fn run(args: TeachArgs) -> Outcome {
    let plan = load(&args.experiment)?;
    if !(args.duration.is_finite() && args.duration > 0.0 && args.duration <= 3600.0) {
        let what = format!("--duration {}: expected seconds, more than 0 and at most 3600", args.duration);
        return Err(Failed::new(Exit::Config, what));
    }
    catch_interrupts()?;
    let demo =
        crate::running::teach::teach(&plan, args.duration, &args.out, |ask| eprintln!("{ask}")).map_err(|e| {
            let exit = match e {
                TeachError::NotARig { .. } => Exit::Config,
                TeachError::Rig(_) | TeachError::Stopped(_) => Exit::RigNotReady,
                TeachError::Output(_) | TeachError::Panicked(_) | TeachError::Write(_) => Exit::Failure,
            };
            Failed { exit, error: e.into() }
        })?;
    println!("{}", args.out.display());
    if demo.interrupted {
        eprintln!("interrupted: the demonstration so far is in {}", args.out.display());
        Ok(Exit::Interrupted)
    } else {
        Ok(Exit::Success)
    }
}
