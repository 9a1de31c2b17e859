//! `softtrack check`: the plan an experiment file gives, with each joint's gains and poles;
//! nothing runs.

use std::fmt::Write as _;

use super::{Outcome, load};
use crate::cli::args::CheckArgs;
use crate::experiment::config::{ControllerLaw, Plan};
use crate::running::exit::Exit;

pub(crate) fn run(args: CheckArgs) -> Outcome {
    print!("{}", describe(&load(&args.experiment)?));
    Ok(Exit::Success)
}

/// The plan as `check` prints it.
pub(crate) fn describe(plan: &Plan) -> String {
    let mut out = String::new();
    let total_s: f64 = plan.cases.iter().map(|c| c.duration_s() * f64::from(c.repetitions)).sum();
    let _ = writeln!(
        out,
        "experiment {}: {} case(s), {} trial(s), {:.1} s of trial time",
        plan.name,
        plan.cases.len(),
        plan.trials(),
        total_s
    );
    if !plan.overrides.is_empty() {
        let _ = writeln!(out, "overrides: {}", plan.overrides.join(" "));
    }
    for case in &plan.cases {
        let backend = match &case.backend {
            crate::experiment::config::BackendPlan::Plant { preset, .. } => format!("plant ({preset:?})"),
            crate::experiment::config::BackendPlan::Plugin { library, .. } => {
                let mode = if library.is_real_time() { ", real time" } else { "" };
                format!("plugin ({}{mode})", library.path().display())
            }
            crate::experiment::config::BackendPlan::Hardware(hw) => {
                let mut parts: Vec<String> = hw.imu.iter().map(|i| format!("IMU {}", i.port)).collect();
                parts.extend(hw.second_imu.as_ref().map(|i| format!("second IMU {}", i.port)));
                parts.extend(hw.imus.iter().map(|(name, i)| format!("IMU {name} {}", i.port)));
                parts.extend(
                    hw.boards().map(|(t, b)| format!("{} {} over {:?}", t.replace('_', " "), b.port, b.protocol)),
                );
                format!("hardware ({})", parts.join(", "))
            }
        };
        let _ = writeln!(
            out,
            "case {}: {} x {:.2} s at {:.4} Hz ({} steps), steady state [{}, {}] s, backend {backend}",
            case.name,
            case.repetitions,
            case.duration_s(),
            1.0 / case.period_s,
            case.steps,
            case.window.start_s,
            case.window.end_s,
        );
        for j in &case.joints {
            let gains = match &j.law {
                ControllerLaw::Gpi { k, xi_wn } => {
                    let design = xi_wn.map_or(String::new(), |(xi, wn)| format!(" from xi = {xi}, wn = {wn} rad/s"));
                    format!("gpi k0 = {:.6}, k1 = {:.6}, k2 = {:.6}, k3 = {:.6}{design}", k[0], k[1], k[2], k[3])
                }
                ControllerLaw::Pid { kp, ki, kd, filter_rad_per_s } => {
                    format!("pid kp = {kp}, ki = {ki}, kd = {kd}, derivative filter {filter_rad_per_s} rad/s")
                }
                ControllerLaw::OpenLoop(p) => {
                    let _ = writeln!(
                        out,
                        "  {} ({}): open loop, PRBS of {} % and {} %, bits of {} s (no feedback)",
                        j.name.as_str(),
                        format!("θ{}", j.index + 1),
                        p.low,
                        p.high,
                        p.bit_s
                    );
                    continue;
                }
            };
            let law = j.controller.feedback;
            let fmt_poles = |poles: Vec<nalgebra::Complex<f64>>| {
                poles.iter().map(|p| format!("{:.4}{:+.4}j", p.re, p.im)).collect::<Vec<_>>().join(", ")
            };
            let continuous = match &j.law {
                ControllerLaw::Gpi { k, .. } => crate::experiment::control::GpiGains { k: *k }.law(&j.model),
                ControllerLaw::Pid { kp, ki, kd, filter_rad_per_s } => crate::experiment::control::PidGains {
                    kp: *kp,
                    ki: *ki,
                    kd: *kd,
                    filter_rad_per_s: *filter_rad_per_s,
                }
                .law(),
                ControllerLaw::OpenLoop(_) => unreachable!("handled above"),
            };
            let _ = writeln!(out, "  {} (θ{}): {gains}", j.name, j.index + 1);
            let _ = writeln!(
                out,
                "    closed-loop poles, s: {}",
                fmt_poles(continuous.continuous_closed_loop_poles(&j.model))
            );
            let _ = writeln!(
                out,
                "    closed-loop poles, z: {}",
                fmt_poles(law.closed_loop_poles(&j.model, case.period_s))
            );
            if let crate::experiment::trajectory::Shape::Topic(t) = &j.trajectory.shape {
                let (package, ty) = t.message.ros_type();
                let _ = writeln!(
                    out,
                    "    reference from the ROS 2 topic {} ({package}/msg/{ty}): {} rad until a message comes, \
                     held still after {} s without one, at most {} rad/s; in real time, not deterministic",
                    t.topic, t.start_rad, t.timeout_s, t.max_velocity_rad_per_s
                );
            }
        }
    }
    out
}
