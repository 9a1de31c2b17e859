//! `softtrack identify`: a model fitted to a record, printed as the TOML to paste.

use super::{Failed, OrExit, Outcome};
use crate::analysis::identify::{Record, describe, identify};
use crate::cli::args::IdentifyArgs;
use crate::running::exit::Exit;

pub(crate) fn run(args: IdentifyArgs) -> Outcome {
    let is_mcap = args.record.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    let record =
        if is_mcap { Record::from_mcap(&args.record, args.joint.as_deref()) } else { Record::from_csv(&args.record) };
    let record = record.or_exit(Exit::Config)?;
    let fit = identify(&record.u, &record.y, record.ts, usize::from(args.order))
        .map_err(|e| Failed::new(Exit::Failure, format!("{}: {e}", args.record.display())))?;
    let joint = record.joint.clone().or(args.joint).unwrap_or_else(|| "abad".into());
    print!("{}", describe(&args.record.display().to_string(), &joint, &record, &fit));
    Ok(Exit::Success)
}
