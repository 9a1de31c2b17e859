use std::process::ExitCode;

use clap::Parser;
use softtrack::cli::args::Cli;
use softtrack::cli::main as run;
use softtrack::running::exit::Exit;

fn main() -> ExitCode {
    fix_mmap_threshold();
    match Cli::try_parse() {
        Ok(cli) => run(cli).into(),
        Err(e) => {
            // clap prints help and version to stdout with success; usage errors to stderr.
            let _ = e.print();
            if e.use_stderr() { Exit::Config.into() } else { Exit::Success.into() }
        }
    }
}

/// glibc maps a block of its mmap threshold or more on its own and gives it back when freed,
/// but raises the threshold to the size of each such block freed (up to 32 MiB). A run's
/// tables free a few blocks of megabytes, and the ones after them then come from the arenas,
/// where they stay as holes. Fixed at 1 MiB, they do not: the 10⁵-case sweep of
/// `cargo bench --bench memory` peaked at 66.4 MB with glibc's rule and at 62.0–62.2 MB with
/// the threshold fixed at 128 KiB, 512 KiB or 1 MiB (one run each, the same hour). Blocks
/// under 1 MiB, such as a trial log's chunk, stay in the arenas as before.
fn fix_mmap_threshold() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets a parameter of glibc's allocator; called first, before any
    // other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
    }
}
