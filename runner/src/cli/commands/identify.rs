//! `softtrack identify`: a model fitted to a record, printed as the TOML to paste.

use super::{Failed, OrExit, Outcome};
use crate::analysis::identify::{Record, describe, identify};
use crate::cli::args::IdentifyArgs;
use crate::running::exit::Exit;

pub(crate) fn run(args: IdentifyArgs) -> Outcome {
    if let Some(joint) = &args.joint {
        softtrack_api::check_joint_name(joint)
            .map_err(|why| Failed::new(Exit::Config, format!("--joint {joint:?}: a joint name {why}")))?;
    }
    let is_mcap = args.record.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    let record =
        if is_mcap { Record::from_mcap(&args.record, args.joint.as_deref()) } else { Record::from_csv(&args.record) };
    let record = record.or_exit(Exit::Config)?;
    let fit = identify(&record.u, &record.y, record.ts, usize::from(args.order))
        .map_err(|e| Failed::new(Exit::Failure, format!("{}: {e}", args.record.display())))?;
    // The name heads the [joints.<name>] table to paste: the log's, the one asked for, or a
    // CSV's file name when it is a joint name (thumb.csv).
    let stem = args.record.file_stem().and_then(|s| s.to_str()).filter(|s| softtrack_api::check_joint_name(s).is_ok());
    let Some(joint) = record.joint.clone().or(args.joint).or(stem.map(String::from)) else {
        return Err(Failed::new(
            Exit::Config,
            format!(
                "{}: which joint is this? Name it with --joint NAME (it heads the [joints.NAME] table to paste)",
                args.record.display()
            ),
        ));
    };
    print!("{}", describe(&args.record.display().to_string(), &joint, &record, &fit));
    Ok(Exit::Success)
}
