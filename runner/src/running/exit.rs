//! The exit codes, as docs/src/exit-codes.md documents them: with the runs that end with them,
//! below the command line, so that the batch code that decides one does not import it.

use std::process::ExitCode;

use crate::running::run::RunOutput;

/// Exit codes, as docs/src/exit-codes.md documents them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Exit {
    /// Everything ran and every trial completed.
    Success = 0,
    /// Results could not be written, or another runtime failure.
    Failure = 1,
    /// Bad command line or experiment file; nothing ran.
    Config = 2,
    /// The run finished but some trials were aborted by the supervisor or the backend.
    TrialsAborted = 4,
    /// The rig could not be opened (nothing ran, no run folder), or it was not ready for a
    /// trial: the safe state could not be sent, the sensor did not answer, or the arm did not
    /// come back to the start. The trials after that one were skipped; the results so far
    /// were written.
    RigNotReady = 5,
    /// Ctrl-C or SIGTERM: the running trial ended in the safe state, the rest did not start,
    /// and the results so far were written.
    Interrupted = 130,
}

impl Exit {
    /// The exit code of a run that wrote its results.
    pub fn of(out: &RunOutput) -> Exit {
        if out.interrupted() {
            Exit::Interrupted
        } else if out.rig_not_ready() {
            Exit::RigNotReady
        } else if out.aborted() > 0 {
            Exit::TrialsAborted
        } else {
            Exit::Success
        }
    }
}

impl From<Exit> for ExitCode {
    fn from(e: Exit) -> ExitCode {
        ExitCode::from(e as u8)
    }
}
