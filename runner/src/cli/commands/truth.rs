//! `softtrack truth`: a rig run's truth from a recorded Motive take, into `RUN_DIR/truth/`.

use super::{Failed, Outcome};
use crate::analysis::truth::TruthError;
use crate::cli::args::TruthArgs;
use crate::records::run_json::RunJsonError;
use crate::running::exit::Exit;
use crate::running::finish::Manifest;

pub(crate) fn truth(args: TruthArgs) -> Outcome {
    let (out, alignments) = crate::analysis::truth::apply(&args.run_dir, &args.take).map_err(|e| {
        // What the command line names is wrong (not a run, not a take, not this run's
        // take): nothing was written.
        let exit = match e {
            TruthError::RunJson(RunJsonError::NotARun { .. })
            | TruthError::Take(_)
            | TruthError::Case { .. }
            | TruthError::NotCovered { .. }
            | TruthError::NoTrials { .. } => Exit::Config,
            _ => Exit::Failure,
        };
        Failed { exit, error: e.into() }
    })?;
    for a in &alignments {
        let found = format!(
            "{}: at {:.4} s into the take (± {:.2} ms), angular speeds correlate {:.4}",
            a.file,
            a.offset_s,
            a.offset_sd_s * 1e3,
            a.correlation
        );
        match &a.no_truth {
            Some(why) => println!("{found}; no truth: {why}"),
            None => println!("{found}"),
        }
    }
    let finished = crate::running::finish::rebuild(&out, Manifest::Write)
        .map_err(|e| Failed { exit: Exit::Failure, error: e.into() })?;
    println!("{}", out.join("alignment.csv").display());
    for path in finished.files {
        println!("{}", path.display());
    }
    Ok(Exit::Success)
}
