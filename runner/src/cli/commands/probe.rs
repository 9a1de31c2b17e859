//! `softtrack probe`: what is on each serial port, and a `[backend.hardware]` to paste.

use softtrack_hardware::probe;

use super::{Failed, Outcome};
use crate::cli::args::ProbeArgs;
use crate::running::exit::Exit;

pub(crate) fn run(args: ProbeArgs) -> Outcome {
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 200.0) {
        let what = format!("--rate-hz {}: expected a rate above 0 and at most 200 Hz", args.rate_hz);
        return Err(Failed::new(Exit::Config, what));
    }
    let ports = if args.ports.is_empty() {
        let ports = serialport::available_ports().map_err(|e| {
            let what = format!("cannot list the serial ports: {e}; name them: softtrack probe /dev/ttyUSB0 ...");
            Failed::new(Exit::Failure, what)
        })?;
        ports.into_iter().map(|p| p.port_name).collect()
    } else {
        args.ports
    };
    if ports.is_empty() {
        return Err(Failed::new(Exit::RigNotReady, "this machine has no serial port; is the USB adapter plugged in?"));
    }
    let mut found = Vec::new();
    for port in ports {
        eprintln!("{port}: asking...");
        match probe::probe(&port) {
            Ok(f) => {
                println!("{port}: {}", f.describe());
                found.push((port, f));
            }
            Err(e) => println!("{port}: cannot open it: {e}"),
        }
    }
    let table = probe::snippet(&found, args.rate_hz)
        .map_err(|missing| Failed::new(Exit::RigNotReady, format!("found {missing}: a rig needs one of each")))?;
    println!("\nFor a loop at {} Hz, paste this into the experiment file, then `softtrack check` it:\n", args.rate_hz);
    print!("{table}");
    Ok(Exit::Success)
}
