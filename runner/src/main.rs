use std::process::ExitCode;

use clap::Parser;
use softtrack::cli::args::Cli;
use softtrack::cli::main as run;
use softtrack::running::exit::Exit;

fn main() -> ExitCode {
    match Cli::try_parse() {
        Ok(cli) => run(cli).into(),
        Err(e) => {
            // clap prints help and version to stdout with success; usage errors to stderr.
            let _ = e.print();
            if e.use_stderr() { Exit::Config.into() } else { Exit::Success.into() }
        }
    }
}
