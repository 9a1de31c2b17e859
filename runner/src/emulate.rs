//! `softtrack emulate`: the rig's bytes from the plant model, over pseudo-terminals, so an
//! experiment can run with `backend.kind = "hardware"` on a machine with no rig.

use std::io::Write;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use softtrack_api::Backend;
use softtrack_hardware::board::{FirmataBoardState, LineBoardState};
use softtrack_hardware::config::{HardwareConfig, Protocol};
use softtrack_hardware::emulator::{BoardSide, Emulator, Faults, Rig, serve_on_ptys};
use softtrack_plant::{Plant, PlantParams, Preset};

use crate::config::{BackendPlan, Case};

/// Emulate the rig of `case`: its joint models, its plant parameters (the mannequin preset
/// when the case runs on hardware), its board protocol and pins (Firmata on the default pins
/// when it names none), at its loop rate. Prints `imu PATH` and `board PATH`, then serves
/// until killed.
pub fn run(case: &Case, faults: Faults, heading_rad: f64) -> std::io::Result<()> {
    let params = match &case.backend {
        BackendPlan::Plant { params, .. } => *params,
        BackendPlan::Hardware(_) => PlantParams::preset(Preset::Mannequin),
    };
    let hw = match &case.backend {
        BackendPlan::Hardware(hw) => hw.clone(),
        BackendPlan::Plant { .. } => default_hardware(),
    };
    let board = match hw.board.protocol {
        Protocol::Firmata => BoardSide::Firmata(FirmataBoardState::new(hw.pin_map())),
        Protocol::Line => BoardSide::Line(LineBoardState::new(hw.board.pumps.len(), hw.board.valves.len())),
    };
    let mut plant = Plant::new(params, case.models, case.period_s);
    plant.reset(case.initial_rad, 0).map_err(std::io::Error::other)?;
    let period = Duration::from_secs_f64(case.period_s);
    let mut emulator = Emulator::new(plant, Rig::facing(heading_rad), board, hw.pump_of_joint, period, faults);
    let stop = AtomicBool::new(false);
    serve_on_ptys(&mut emulator, &stop, |imu, board| {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "imu {imu}\nboard {board}");
        let _ = out.flush();
    })
}

fn default_hardware() -> HardwareConfig {
    let t: toml::Table = toml::from_str("imu.port = \"\"\nboard.port = \"\"").expect("literal TOML");
    t.try_into().expect("the defaults deserialise")
}
