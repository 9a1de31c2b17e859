use std::process::ExitCode;

use clap::Parser;
use softtrack::cli::args::Cli;
use softtrack::cli::main as run;
use softtrack::running::exit::Exit;

fn main() -> ExitCode {
    fix_allocator_thresholds();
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
/// and gives back the free top of a heap past its trim threshold; by its own rule both rise
/// with each large block freed (the mmap threshold to the block's size, up to 32 MiB, the
/// trim threshold to twice that). A run's tables free a few blocks of megabytes, and then the
/// later ones came from the arenas and stayed there. Both fixed, the 10⁵-case sweep of
/// `cargo bench --bench memory` peaked at 62.4 MB against 66.4–67.6 MB by glibc's rule (by
/// `/usr/bin/time`, one run each, the same hour). The trim threshold is not glibc's fixed
/// default, 128 KiB: there, a small run's trials gave back and faulted in their buffers trial
/// after trial, and q1..q8 as eight processes took 314–378 ms against 293–375 ms by glibc's
/// rule and 290–347 ms at 512 KiB (six rounds each, interleaved). Blocks under 1 MiB, such as
/// a trial log's chunk, stay in the arenas as before.
fn fix_allocator_thresholds() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets parameters of glibc's allocator; called first, before any
    // other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 10);
    }
}
