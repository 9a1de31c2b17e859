//! The command line, on top of everything: the arguments as clap declares them (`args`), one
//! module per subcommand that turns them into ready objects and calls the library
//! (`commands`), and here only the dispatch and the one printer of every command's error with
//! its causes.
//!
//! May use: every layer below. This file itself names only `args`, `commands` and the exit
//! codes (`running::exit`).

pub mod args;
pub(crate) mod commands;

use crate::cli::args::{Cli, Cmd};
use crate::cli::commands::Failed;
use crate::running::exit::Exit;

/// Run the command `cli` names; its exit code.
pub fn main(cli: Cli) -> Exit {
    let outcome = match cli.command {
        Some(Cmd::Run(args)) => commands::run::run(args),
        Some(Cmd::Check(args)) => commands::check::run(args),
        Some(Cmd::Emulate(args)) => commands::emulate::run(args),
        Some(Cmd::Teach(args)) => commands::teach::run(args),
        Some(Cmd::Resume(args)) => commands::run::resume(args),
        Some(Cmd::Rerun(args)) => commands::run::rerun(args),
        Some(Cmd::Merge(args)) => commands::merge::merge(args),
        Some(Cmd::Report(args)) => commands::report::report(args),
        Some(Cmd::Truth(args)) => commands::truth::truth(args),
        Some(Cmd::Urdf(args)) => commands::urdf::run(args),
        Some(Cmd::Identify(args)) => commands::identify::run(args),
        Some(Cmd::Gains(args)) => commands::gains::run(args),
        Some(Cmd::Probe(args)) => commands::probe::run(args),
        Some(Cmd::Export(args)) => commands::export::run(args),
        Some(Cmd::Completions(args)) => commands::completions::completions(args),
        Some(Cmd::Man) => commands::completions::man(),
        Some(Cmd::Schema) => commands::completions::schema(),
        None => commands::run::run(cli.run),
    };
    outcome.unwrap_or_else(|Failed { exit, error }| {
        eprint!("{}", error_chain(&*error));
        exit
    })
}

/// `error: …` and each cause on its own line: how every command reports what ended it.
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = format!("error: {e}\n");
    let mut source = e.source();
    while let Some(s) = source {
        out.push_str(&format!("  caused by: {s}\n"));
        source = s.source();
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_chain_shows_every_cause_in_order() {
        let inner = std::io::Error::other("disk full");
        let outer = crate::storage::WriteError::new(std::path::Path::new("x/summary.csv"), inner);
        let text = super::error_chain(&outer);
        assert!(text.starts_with("error: "), "{text}");
        let mut source = std::error::Error::source(&outer);
        let mut lines = text.lines().skip(1);
        while let Some(s) = source {
            assert_eq!(lines.next(), Some(format!("  caused by: {s}").as_str()));
            source = s.source();
        }
        assert_eq!(lines.next(), None);
    }
}
