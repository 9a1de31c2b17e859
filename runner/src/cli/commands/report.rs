//! `softtrack report`: a folder's tables, plots and report page rebuilt from its logs.

use super::{Failed, Outcome};
use crate::cli::args::ReportArgs;
use crate::records::run_json::RunJsonError;
use crate::running::exit::Exit;
use crate::running::finish::FinishError;

pub(crate) fn report(args: ReportArgs) -> Outcome {
    let finished =
        crate::running::finish::rebuild(&args.run_dir, crate::running::finish::Manifest::Keep).map_err(|e| {
            // A folder that is not a run is a bad command line, as for resume.
            let exit = match e {
                FinishError::RunJson(RunJsonError::NotARun { .. }) | FinishError::NotFullLogs { .. } => Exit::Config,
                _ => Exit::Failure,
            };
            Failed { exit, error: e.into() }
        })?;
    for path in finished.files {
        println!("{}", path.display());
    }
    Ok(Exit::Success)
}
