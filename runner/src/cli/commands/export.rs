//! `softtrack export`: trial logs as CSV.

use super::{Failed, Outcome};
use crate::analysis::export::ExportError;
use crate::cli::args::ExportArgs;
use crate::running::exit::Exit;

pub(crate) fn run(args: ExportArgs) -> Outcome {
    let written = crate::analysis::export::export(&args.input, args.out.as_deref()).map_err(|e| {
        // Neither a log nor a run folder is a bad command line; a log that cannot be read or
        // a CSV that cannot be written is a runtime failure.
        let exit = if matches!(e, ExportError::Input { .. }) { Exit::Config } else { Exit::Failure };
        Failed { exit, error: e.into() }
    })?;
    for path in written {
        println!("{}", path.display());
    }
    Ok(Exit::Success)
}
