//! `softtrack emulate`: the experiment's rig over pseudo-terminals.

use softtrack_hardware::emulator::Faults;

use super::{Failed, Outcome, load};
use crate::cli::args::EmulateArgs;
use crate::running::exit::Exit;

pub(crate) fn run(args: EmulateArgs) -> Outcome {
    let plan = load(&args.experiment)?;
    if !(0.0..=30.0).contains(&args.board_boot) {
        return Err(Failed::new(
            Exit::Config,
            format!("--board-boot {}: expected seconds, from 0 to 30", args.board_boot),
        ));
    }
    let faults = Faults {
        drop_every: args.drop_every,
        corrupt_every: args.corrupt_every,
        stall_after_s: args.stall_after,
        freeze_after_s: args.freeze_after,
        disconnect_after_s: args.disconnect_after,
        implausible_after_s: args.implausible_after,
        slip_after_s: args.slip_after,
        board_disconnect_after_s: args.board_disconnect_after,
        board_mute_after_s: args.board_mute_after,
        sensor_lost_after_s: args.sensor_lost_after,
    };
    let boot = std::time::Duration::from_secs_f64(args.board_boot);
    let parts = crate::running::emulate::Parts {
        boot,
        silent: args.board_silent,
        external: args.external_board,
        imu_factory: args.imu_factory,
    };
    if !(args.natnet_rate.is_finite() && (1.0..=1000.0).contains(&args.natnet_rate)) {
        return Err(Failed::new(Exit::Config, format!("--natnet-rate {}: expected 1 to 1000 Hz", args.natnet_rate)));
    }
    let bad = |flag: &str, value: f64, expected: &str| {
        Err(Failed::new(Exit::Config, format!("{flag} {value}: expected {expected}")))
    };
    if !(args.natnet_latency.is_finite() && (0.0..=1000.0).contains(&args.natnet_latency)) {
        return bad("--natnet-latency", args.natnet_latency, "0 to 1000 ms");
    }
    if !(args.natnet_drift.is_finite() && args.natnet_drift.abs() <= 10_000.0) {
        return bad("--natnet-drift", args.natnet_drift, "-10000 to 10000 ppm");
    }
    if !(0.0..=0.5).contains(&args.natnet_occlusion) {
        return bad("--natnet-occlusion", args.natnet_occlusion, "0 to 0.5");
    }
    if !(args.natnet_noise.is_finite() && (0.0..=0.1).contains(&args.natnet_noise)) {
        return bad("--natnet-noise", args.natnet_noise, "0 to 0.1 rad");
    }
    let stop_after = match args.natnet_stop_after {
        Some(s) => match std::time::Duration::try_from_secs_f64(s) {
            Ok(d) => Some(d),
            Err(_) => return bad("--natnet-stop-after", s, "a number of seconds >= 0"),
        },
        None => None,
    };
    let mocap = args.natnet.map(|at| crate::running::emulate::Mocap {
        at,
        group: args.natnet_multicast,
        version: args.natnet_version,
        rate_hz: args.natnet_rate,
        log: args.natnet_log.clone(),
        take: args.natnet_take.clone(),
        latency: std::time::Duration::from_secs_f64(args.natnet_latency / 1e3),
        drift_ppm: args.natnet_drift,
        occlusion: args.natnet_occlusion,
        noise_rad: args.natnet_noise,
        stop_after,
    });
    crate::running::emulate::run(
        &plan.cases[0],
        faults,
        parts,
        args.hand,
        args.heading,
        mocap,
        args.plant_log.as_deref(),
    )
    .map_err(|e| Failed::new(Exit::Failure, format!("emulator: {e}")))?;
    Ok(Exit::Success)
}
