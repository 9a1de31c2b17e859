//! One module per subcommand, each turning its arguments into ready objects and calling the
//! library. A command gives its exit code, or the error that ended it with the code that
//! error gives; `cli` prints every such error the same way, with its whole cause chain.

pub(crate) mod check;
pub(crate) mod completions;
pub(crate) mod emulate;
pub(crate) mod export;
pub(crate) mod gains;
pub(crate) mod identify;
pub(crate) mod merge;
pub(crate) mod probe;
pub(crate) mod report;
pub(crate) mod run;
pub(crate) mod teach;
pub(crate) mod truth;
pub(crate) mod urdf;

use std::error::Error;

use crate::cli::args::ExperimentArgs;
use crate::experiment::config::Plan;
use crate::running::exit::Exit;

/// What ended a command early: the error to print and the exit code it gives.
#[derive(Debug)]
pub(crate) struct Failed {
    pub exit: Exit,
    pub error: Box<dyn Error + Send + Sync>,
}

/// How a command ended: its exit code, or why it failed.
pub(crate) type Outcome = Result<Exit, Failed>;

impl Failed {
    /// A failure that is only a message, with no cause behind it.
    pub(crate) fn new(exit: Exit, message: impl Into<String>) -> Failed {
        Failed { exit, error: message.into().into() }
    }
}

/// `result`'s error as a failure with exit code `exit`.
pub(crate) trait OrExit<T> {
    fn or_exit(self, exit: Exit) -> Result<T, Failed>;
}

impl<T, E: Into<Box<dyn Error + Send + Sync>>> OrExit<T> for Result<T, E> {
    fn or_exit(self, exit: Exit) -> Result<T, Failed> {
        self.map_err(|e| Failed { exit, error: e.into() })
    }
}

/// The experiment the arguments name, with its `--set` overrides.
fn load(args: &ExperimentArgs) -> Result<Plan, Failed> {
    let path = args.experiment.as_ref().expect("clap requires it");
    crate::experiment::config::load(path, &args.set).or_exit(Exit::Config)
}

/// Catch Ctrl-C and SIGTERM before anything moves, so that they end the command cleanly.
fn catch_interrupts() -> Result<(), Failed> {
    crate::trial::supervisor::catch_interrupts()
        .map_err(|e| Failed::new(Exit::Failure, format!("cannot catch Ctrl-C: {e}")))
}
