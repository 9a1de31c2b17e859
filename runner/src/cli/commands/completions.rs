//! `softtrack completions`, `softtrack man` and `softtrack schema`: what shells, `man` and
//! editors read, made from the definitions of the arguments and of the experiment format, so
//! they never fall behind them.

use clap::CommandFactory;

use super::{Failed, Outcome};
use crate::cli::args::{Cli, CompletionsArgs};
use crate::running::exit::Exit;

pub(crate) fn completions(args: CompletionsArgs) -> Outcome {
    clap_complete::generate(args.shell, &mut Cli::command(), "softtrack", &mut std::io::stdout());
    Ok(Exit::Success)
}

pub(crate) fn man() -> Outcome {
    clap_mangen::Man::new(Cli::command())
        .render(&mut std::io::stdout())
        .map_err(|e| Failed::new(Exit::Failure, format!("cannot write the manual page: {e}")))?;
    Ok(Exit::Success)
}

pub(crate) fn schema() -> Outcome {
    print!("{}", crate::experiment::config::schema::text());
    Ok(Exit::Success)
}
