//! `softtrack merge`: the shards' folders joined into one.

use super::{Failed, Outcome};
use crate::cli::args::MergeArgs;
use crate::running::exit::Exit;

pub(crate) fn merge(args: MergeArgs) -> Outcome {
    let summary = crate::running::batch::merge(&args.shards, &args.out)
        .map_err(|e| Failed { exit: e.exit(), error: e.into() })?;
    println!("{}", args.out.display());
    Ok(if summary.counts.not_completed > 0 { Exit::TrialsAborted } else { Exit::Success })
}
