//! The `[backend.hardware]` section of an experiment file, and opening the rig from it.

use std::time::Duration;

use nalgebra::{Unit, Vector3};
use serde::{Deserialize, Serialize};
use softtrack_api::{Backend, BackendError};

use crate::backend::{Actuators, Hardware, Mapping};
use crate::board::{Board, FirmataBoard, LineBoard, PinMap, ValvePin};
use crate::imu::ImuLimits;
use crate::kinematics::OrientationMapping;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HardwareConfig {
    pub imu: ImuConfig,
    pub board: BoardConfig,
    #[serde(default)]
    pub mapping: MappingConfig,
    /// The pump (and valve) of each joint, `[abad, fe]`.
    #[serde(default = "default_pump_of_joint")]
    pub pump_of_joint: [usize; 2],
}

fn default_pump_of_joint() -> [usize; 2] {
    [0, 1]
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    /// The upper-arm IMU's serial port, e.g. "/dev/ttyUSB0".
    pub port: String,
    #[serde(default = "default_imu_baud")]
    pub baud: u32,
    /// The trial aborts when no valid quaternion frame arrives for this long.
    #[serde(default = "default_silence_ms")]
    pub silence_ms: u64,
    /// Identical consecutive frames tolerated before the sensor counts as frozen.
    #[serde(default = "default_max_repeats")]
    pub max_repeats: u32,
}

fn default_imu_baud() -> u32 {
    115_200
}
fn default_silence_ms() -> u64 {
    100
}
fn default_max_repeats() -> u32 {
    50
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    Firmata,
    Line,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardConfig {
    #[serde(default = "default_protocol")]
    pub protocol: Protocol,
    pub port: String,
    #[serde(default = "default_board_baud")]
    pub baud: u32,
    /// Firmata: the PWM pin of each pump. Line protocol: one entry per pump (the pins are the
    /// firmware's business).
    #[serde(default = "default_pumps")]
    pub pumps: Vec<u8>,
    #[serde(default = "default_valves")]
    pub valves: Vec<ValveConfig>,
    /// Line protocol: the board vents by itself after this long without a valid line.
    #[serde(default = "default_watchdog_ms")]
    pub watchdog_ms: u64,
}

fn default_protocol() -> Protocol {
    Protocol::Firmata
}
fn default_board_baud() -> u32 {
    57_600
}
fn default_pumps() -> Vec<u8> {
    vec![9, 10]
}
fn default_valves() -> Vec<ValveConfig> {
    vec![ValveConfig { pin: 7, vent_high: false }, ValveConfig { pin: 8, vent_high: false }]
}
fn default_watchdog_ms() -> u64 {
    200
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValveConfig {
    pub pin: u8,
    /// Whether a high level vents. Wire valves to vent when unpowered (false here).
    #[serde(default)]
    pub vent_high: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MappingConfig {
    /// The sensor axis along the upper arm, towards the elbow.
    pub arm_axis: [f64; 3],
    /// "Up" in the shoulder frame (−x: the arm hangs along +x at θ = 0).
    pub up: [f64; 3],
}

impl Default for MappingConfig {
    fn default() -> Self {
        MappingConfig { arm_axis: [1.0, 0.0, 0.0], up: [-1.0, 0.0, 0.0] }
    }
}

impl HardwareConfig {
    /// The first field out of range, as (key under `backend.hardware`, what is allowed).
    pub fn check(&self) -> Result<(), (&'static str, &'static str)> {
        let unit = |v: [f64; 3]| v.iter().all(|x| x.is_finite()) && Vector3::from(v).norm() > 1e-6;
        if !unit(self.mapping.arm_axis) {
            return Err(("mapping.arm_axis", "a finite, non-zero vector"));
        }
        if !unit(self.mapping.up) {
            return Err(("mapping.up", "a finite, non-zero vector"));
        }
        if self.board.pumps.is_empty() {
            return Err(("board.pumps", "at least one pump"));
        }
        if self.pump_of_joint.iter().any(|&p| p >= self.board.pumps.len()) {
            return Err(("pump_of_joint", "pump indices below the number of board.pumps"));
        }
        if !(20..=5000).contains(&self.board.watchdog_ms) {
            return Err(("board.watchdog_ms", "between 20 and 5000"));
        }
        if self.imu.silence_ms == 0 {
            return Err(("imu.silence_ms", "more than 0"));
        }
        Ok(())
    }

    pub fn pin_map(&self) -> PinMap {
        PinMap {
            pumps: self.board.pumps.clone(),
            valves: self.board.valves.iter().map(|v| ValvePin { pin: v.pin, vent_high: v.vent_high }).collect(),
        }
    }

    /// Open both ports and connect; the board hears the safe state first.
    pub fn open(&self) -> Result<Box<dyn Backend + Send>, BackendError> {
        let open = |port: &str, baud: u32| {
            serialport::new(port, baud)
                .timeout(Duration::from_millis(5))
                .open_native()
                .map_err(|e| BackendError::Open(format!("{port}: {e}")))
        };
        let imu = open(&self.imu.port, self.imu.baud)?;
        // Frames queued before this trial are stale: the loop must see the arm as it is now.
        serialport::SerialPort::clear(&imu, serialport::ClearBuffer::Input)
            .map_err(|e| BackendError::Open(format!("{}: {e}", self.imu.port)))?;
        let link = open(&self.board.port, self.board.baud)?;
        let limits =
            ImuLimits { silence: Duration::from_millis(self.imu.silence_ms), max_repeats: self.imu.max_repeats };
        let mapping = Mapping::Orientation(OrientationMapping {
            arm_axis: Unit::new_normalize(Vector3::from(self.mapping.arm_axis)),
            up: Unit::new_normalize(Vector3::from(self.mapping.up)),
        });
        let actuators = Actuators {
            pump_of_joint: self.pump_of_joint,
            pumps: self.board.pumps.len(),
            valves: self.board.valves.len(),
        };
        let board: Box<dyn Board + Send> = match self.board.protocol {
            Protocol::Firmata => Box::new(FirmataBoard::new(link, self.pin_map())),
            Protocol::Line => Box::new(LineBoard::new(link, Duration::from_millis(self.board.watchdog_ms))),
        };
        Ok(Box::new(Hardware::connect(imu, limits, board, mapping, actuators)?))
    }
}
