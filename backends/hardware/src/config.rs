//! The `[backend.hardware]` section of an experiment file, and opening the rig from it.

use std::time::Duration;

use nalgebra::{Unit, Vector3};
use serde::{Deserialize, Serialize};
use softtrack_api::{Backend, BackendError};

use crate::backend::{Actuators, Hardware, Mapping, StartCheck};
use crate::board::{Board, Boards, FirmataBoard, LineBoard, PinMap, ValvePin};
use crate::imu::ImuLimits;
use crate::kinematics::{AxisMap, AxisMapping, EulerAxis, OrientationMapping};
use crate::{detect, witmotion};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HardwareConfig {
    /// The IMU that paces the loop and gives the joint angles.
    pub imu: ImuConfig,
    /// The pneumatic board: its protocol, port, and the pins of its pumps and valves.
    pub board: BoardConfig,
    /// A second IMU on the arm, upper arm or forearm, that cross-checks the first (`imu`,
    /// which paces the loop and gives the angles).
    pub second_imu: Option<ImuConfig>,
    /// The largest difference allowed between the two IMUs' joint angles, in rad.
    #[serde(default = "default_imu_agreement_rad")]
    pub imu_agreement_rad: f64,
    /// A second board, for rigs with one microcontroller per actuator. Its pumps and valves
    /// are numbered after the first board's.
    pub second_board: Option<BoardConfig>,
    /// How the IMU's orientation becomes the two joint angles.
    #[serde(default)]
    pub mapping: MappingConfig,
    /// The pump (and valve) of each joint, `[abad, fe]`, numbered across the boards.
    #[serde(default = "default_pump_of_joint")]
    pub pump_of_joint: [usize; 2],
    /// When a trial after the first may start: the arm back at the start, at rest.
    #[serde(default)]
    pub start_check: StartCheckConfig,
}

/// When a trial after the first may start: the arm back at the start pose, at rest.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct StartCheckConfig {
    /// Both angles within this of the trial's initial angles, in rad.
    pub tolerance_rad: f64,
    /// For this long without a break, in s.
    pub hold_s: f64,
    /// The run stops if the arm is not back by then, in s.
    pub timeout_s: f64,
}

impl Default for StartCheckConfig {
    fn default() -> Self {
        // 0.05 rad is about 3°: more than an IMU's drift over a trial, less than any move of
        // the paper. The vented mannequin arm falls back to rest within a few seconds.
        StartCheckConfig { tolerance_rad: 0.05, hold_s: 0.5, timeout_s: 30.0 }
    }
}

fn default_imu_agreement_rad() -> f64 {
    // Two int16 quaternions resolve a few 1e-4 rad, and two straps settle differently by a
    // few mrad; 0.05 rad (about 3°) is well above both and well below any slipped strap.
    0.05
}

fn default_pump_of_joint() -> [usize; 2] {
    [0, 1]
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    /// The upper-arm IMU's serial port, e.g. "/dev/ttyUSB0".
    pub port: String,
    /// The sensor's serial speed; a sensor found at another is refused, with the
    /// `imu.configure` that sets this one.
    #[serde(default = "default_imu_baud")]
    pub baud: u32,
    /// The trial aborts when no valid quaternion frame arrives for this long.
    #[serde(default = "default_silence_ms")]
    pub silence_ms: u64,
    /// Identical consecutive frames tolerated before the sensor counts as frozen.
    #[serde(default = "default_max_repeats")]
    pub max_repeats: u32,
    /// Configure the sensor when the port opens. Without this table the sensor is used as
    /// it is set.
    pub configure: Option<ImuSetup>,
}

/// Frame types an IMU can be told to send.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ImuOutput {
    Time,
    Acceleration,
    AngularVelocity,
    Angle,
    Quaternion,
}

impl ImuOutput {
    fn frame_type(self) -> u8 {
        match self {
            ImuOutput::Time => 0x50,
            ImuOutput::Acceleration => 0x51,
            ImuOutput::AngularVelocity => 0x52,
            ImuOutput::Angle => 0x53,
            ImuOutput::Quaternion => 0x59,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ImuSetup {
    /// Output rate: one of 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200 Hz.
    pub rate_hz: f64,
    /// Frame types to send; the backend needs `quaternion`.
    #[serde(default = "default_outputs")]
    pub outputs: Vec<ImuOutput>,
    /// Switch the sensor to this baud rate (4800 to 921600), then talk to it at that rate.
    /// Without `save` it falls back to `imu.baud` at its next power-up.
    pub baud: Option<u32>,
    /// Also write the settings to the sensor's flash.
    #[serde(default)]
    pub save: bool,
}

fn default_outputs() -> Vec<ImuOutput> {
    vec![ImuOutput::Quaternion, ImuOutput::Angle]
}

impl ImuSetup {
    /// The command bytes, in two parts: unlock, output content, rate and baud, sent at the
    /// old baud rate; then, at the new one, unlock and save if asked.
    pub fn commands(&self) -> Option<(Vec<u8>, Vec<u8>)> {
        let content =
            self.outputs.iter().try_fold(0u16, |bits, o| Some(bits | witmotion::content_bit(o.frame_type())?))?;
        let mut setup = witmotion::unlock().to_vec();
        setup.extend(witmotion::command(witmotion::register::CONTENT, content));
        setup.extend(witmotion::command(witmotion::register::RATE, witmotion::rate_code(self.rate_hz)?));
        if let Some(baud) = self.baud {
            setup.extend(witmotion::command(witmotion::register::BAUD, witmotion::baud_code(baud)?));
        }
        let mut save = Vec::new();
        if self.save {
            save.extend(witmotion::unlock());
            save.extend(witmotion::save());
        }
        Some((setup, save))
    }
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

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    Firmata,
    Line,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct BoardConfig {
    /// `firmata` (StandardFirmata) or `line` (softtrack's line protocol, with a heartbeat).
    #[serde(default = "default_protocol")]
    pub protocol: Protocol,
    /// The board's serial port, e.g. "/dev/ttyACM0".
    pub port: String,
    /// The firmware's serial speed (StandardFirmata: 57600).
    #[serde(default = "default_board_baud")]
    pub baud: u32,
    /// Firmata: the PWM pin of each pump. Line protocol: one entry per pump (the pins are the
    /// firmware's business).
    #[serde(default = "default_pumps")]
    pub pumps: Vec<u8>,
    /// One entry per valve, in the order of the pumps they belong to.
    #[serde(default = "default_valves")]
    pub valves: Vec<ValveConfig>,
    /// Line protocol: the board vents by itself after this long without a valid line, and
    /// the host counts it as gone once a heartbeat has gone unanswered this long.
    #[serde(default = "default_watchdog_ms")]
    pub watchdog_ms: u64,
    /// How long to wait for the board to say who it is after its port opens (an Uno resets
    /// then, and its bootloader and StandardFirmata's start take about 2 s).
    #[serde(default = "default_handshake_ms")]
    pub handshake_ms: u64,
}

impl ImuConfig {
    /// The first field out of range; `keys` name its silence, rate, outputs and baud keys.
    fn check(&self, keys: [&'static str; 4]) -> Result<(), (&'static str, &'static str)> {
        if self.silence_ms == 0 {
            return Err((keys[0], "more than 0"));
        }
        if let Some(setup) = &self.configure {
            if witmotion::rate_code(setup.rate_hz).is_none() {
                return Err((keys[1], "one of 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200"));
            }
            if !setup.outputs.contains(&ImuOutput::Quaternion) {
                return Err((keys[2], "a list that includes \"quaternion\""));
            }
            if setup.baud.is_some_and(|b| witmotion::baud_code(b).is_none()) {
                return Err((keys[3], "one of 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600"));
            }
            // What does not fit on the line, the sensor does not send: the loop would run slow.
            let baud = setup.baud.unwrap_or(self.baud);
            if detect::bits_per_s(setup.outputs.len(), setup.rate_hz) > f64::from(baud) {
                return Err((
                    keys[3],
                    "a baud that carries the outputs at rate_hz (each frame type needs 110 bit/s per Hz: \
                     quaternion and angle at 100 Hz need 22000, so 38400 or more)",
                ));
            }
        }
        Ok(())
    }

    fn limits(&self) -> ImuLimits {
        ImuLimits { silence: Duration::from_millis(self.silence_ms), max_repeats: self.max_repeats }
    }

    /// Open the port, configure the sensor if asked, and listen to what it sends: it must
    /// send quaternions near `rate_hz`, or the rig is refused with the keys that fix it.
    /// `table` is `imu` or `second_imu`, for messages.
    fn open(&self, table: &str, rate_hz: f64) -> Result<serialport::TTYPort, BackendError> {
        let mut imu = open_port(&self.port, self.baud)?;
        if let Some(setup) = &self.configure {
            let (commands, save) = setup.commands().expect("checked: rate and baud have codes");
            let configuring =
                |e: &dyn std::fmt::Display| BackendError::Open(format!("{}: configuring the IMU: {e}", self.port));
            std::io::Write::write_all(&mut imu, &commands).map_err(|e| configuring(&e))?;
            // The sensor applies each register write within a few milliseconds.
            std::thread::sleep(Duration::from_millis(50));
            if let Some(baud) = setup.baud {
                serialport::SerialPort::set_baud_rate(&mut imu, baud).map_err(|e| configuring(&e))?;
            }
            if !save.is_empty() {
                std::io::Write::write_all(&mut imu, &save).map_err(|e| configuring(&e))?;
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        let clear = |imu: &serialport::TTYPort| {
            serialport::SerialPort::clear(imu, serialport::ClearBuffer::Input)
                .map_err(|e| BackendError::Open(format!("{}: {e}", self.port)))
        };
        clear(&imu)?;
        let baud = self.configure.as_ref().and_then(|s| s.baud).unwrap_or(self.baud);
        let heard = detect::listen(&mut imu, baud, detect::LISTEN)
            .map_err(|e| BackendError::Open(format!("{table} {}: {e}", self.port)))?;
        self.judge(table, &mut imu, &heard, rate_hz)?;
        // Frames queued before this trial are stale: the loop must see the arm as it is now.
        clear(&imu)?;
        Ok(imu)
    }

    /// Whether what the sensor sent can pace a loop at `rate_hz`; if not, why, and the keys
    /// that fix it. With no valid frame at all, the other standard bauds are tried, to say
    /// which one the sensor speaks.
    fn judge(
        &self,
        table: &str,
        imu: &mut serialport::TTYPort,
        heard: &detect::Heard,
        rate_hz: f64,
    ) -> Result<(), BackendError> {
        let port = &self.port;
        let refuse = |what: String| Err(BackendError::NotReady(format!("{table} {port}: {what}")));
        let seconds = heard.window.as_secs_f64();
        if !heard.valid() {
            let mut found = None;
            for b in detect::BAUD_ORDER.into_iter().filter(|&b| b != heard.baud) {
                if serialport::SerialPort::set_baud_rate(imu, b).is_err() {
                    continue;
                }
                let _ = serialport::SerialPort::clear(imu, serialport::ClearBuffer::Input);
                if let Ok(h) = detect::listen(imu, b, detect::LISTEN_PER_BAUD)
                    && h.valid()
                {
                    found = Some(h);
                    break;
                }
            }
            let here = if heard.bytes == 0 {
                format!("nothing at all in {seconds:.1} s at {} baud", heard.baud)
            } else {
                format!(
                    "no valid WitMotion frame at {} baud ({} bytes of noise in {seconds:.1} s)",
                    heard.baud, heard.bytes
                )
            };
            return match found {
                Some(h) => {
                    let mut fix = format!("{table}.baud = {}", h.baud);
                    let what = if h.sends_quaternions() {
                        format!("quaternions at {} Hz", h.rate_hz(0x59).round())
                    } else {
                        fix += &format!("\n    {}", detect::configure_line(table, h.baud, rate_hz));
                        format!("{} at {} Hz, but no quaternion", h.outputs(), h.output_rate_hz())
                    };
                    refuse(format!("{here}; the sensor speaks {} baud, and sends {what}. Set:\n    {fix}", h.baud))
                }
                None if heard.bytes == 0 => refuse(format!(
                    "{here}, nor at any other standard baud: is the sensor powered, and is this its port?"
                )),
                None => refuse(format!(
                    "{here}, and none at any other standard baud: is it a WitMotion sensor in its standard protocol?"
                )),
            };
        }
        let line = detect::configure_line(table, heard.baud, rate_hz);
        if !heard.sends_quaternions() {
            return refuse(format!(
                "the sensor sends {} at {} Hz ({} baud), but no quaternion, which softtrack reads. Set:\n    {line}",
                heard.outputs(),
                heard.output_rate_hz(),
                heard.baud
            ));
        }
        let q = heard.rate_hz(0x59);
        if !(0.8 * rate_hz..=1.25 * rate_hz).contains(&q) {
            let fits = if f64::from(heard.baud) < detect::bits_per_s(heard.frames.len(), rate_hz) {
                format!(
                    " ({} frame types at {rate_hz} Hz need {} bit/s, more than {} baud carries)",
                    heard.frames.len(),
                    detect::bits_per_s(heard.frames.len(), rate_hz),
                    heard.baud
                )
            } else {
                String::new()
            };
            return refuse(format!(
                "the sensor sends quaternions at {q:.0} Hz, far from trial.rate_hz = {rate_hz}, and it paces the \
                 loop{fits}. Set:\n    {line}"
            ));
        }
        Ok(())
    }
}

/// A serial port with a short read timeout: each timeout is a chance to check the limits.
fn open_port(port: &str, baud: u32) -> Result<serialport::TTYPort, BackendError> {
    serialport::new(port, baud)
        .timeout(Duration::from_millis(5))
        .open_native()
        .map_err(|e| BackendError::Open(format!("{port}: {e}")))
}

impl BoardConfig {
    pub fn pin_map(&self) -> PinMap {
        PinMap {
            pumps: self.pumps.clone(),
            valves: self.valves.iter().map(|v| ValvePin { pin: v.pin, vent_high: v.vent_high }).collect(),
        }
    }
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
fn default_handshake_ms() -> u64 {
    crate::board::DEFAULT_HANDSHAKE.as_millis() as u64
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ValveConfig {
    /// Firmata: the valve's digital pin. Line protocol: its number on the board.
    pub pin: u8,
    /// Whether a high level vents. Wire valves to vent when unpowered (false here).
    #[serde(default)]
    pub vent_high: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum MappingKind {
    /// The arm's direction from the IMU's orientation, calibrated each trial.
    Orientation,
    /// Each joint from one Euler angle of the IMU, with a sign and an offset.
    Axis,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum EulerAxisConfig {
    Roll,
    Pitch,
    Yaw,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct AxisMapConfig {
    /// The Euler angle of the IMU (`roll`, `pitch` or `yaw`) that follows the joint.
    pub axis: EulerAxisConfig,
    /// 1 or −1: whether the joint angle grows with that Euler angle or against it.
    #[serde(default = "default_sign")]
    pub sign: f64,
    /// Calibrated away at each trial's start; kept for rigs that log raw angles.
    #[serde(default)]
    pub offset_rad: f64,
}

fn default_sign() -> f64 {
    1.0
}

/// One table for both mappings; `check` says which keys belong to which kind.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MappingConfig {
    /// `orientation` (the arm's direction, calibrated each trial) or `axis` (one Euler angle
    /// per joint).
    #[serde(default = "default_mapping_kind")]
    pub kind: MappingKind,
    /// orientation: the sensor axis along the upper arm, towards the elbow.
    #[serde(default = "default_arm_axis")]
    pub arm_axis: [f64; 3],
    /// orientation: "up" in the shoulder frame (−x: the arm hangs along +x at θ = 0).
    #[serde(default = "default_up")]
    pub up: [f64; 3],
    /// axis: the Euler angle that follows AB/AD.
    pub abad: Option<AxisMapConfig>,
    /// axis: the Euler angle that follows F/E.
    pub fe: Option<AxisMapConfig>,
}

fn default_mapping_kind() -> MappingKind {
    MappingKind::Orientation
}
fn default_arm_axis() -> [f64; 3] {
    [1.0, 0.0, 0.0]
}
fn default_up() -> [f64; 3] {
    [-1.0, 0.0, 0.0]
}

impl Default for MappingConfig {
    fn default() -> Self {
        MappingConfig {
            kind: MappingKind::Orientation,
            arm_axis: default_arm_axis(),
            up: default_up(),
            abad: None,
            fe: None,
        }
    }
}

impl MappingConfig {
    fn mapping(&self) -> Mapping {
        match self.kind {
            MappingKind::Orientation => Mapping::Orientation(OrientationMapping {
                arm_axis: Unit::new_normalize(Vector3::from(self.arm_axis)),
                up: Unit::new_normalize(Vector3::from(self.up)),
            }),
            MappingKind::Axis => {
                let map = |c: Option<AxisMapConfig>| {
                    let c = c.expect("checked: both joints are mapped");
                    let axis = match c.axis {
                        EulerAxisConfig::Roll => EulerAxis::Roll,
                        EulerAxisConfig::Pitch => EulerAxis::Pitch,
                        EulerAxisConfig::Yaw => EulerAxis::Yaw,
                    };
                    AxisMap { axis, sign: c.sign, offset_rad: c.offset_rad }
                };
                Mapping::Axis(AxisMapping([map(self.abad), map(self.fe)]))
            }
        }
    }
}

impl HardwareConfig {
    /// The first field out of range, as (key under `backend.hardware`, what is allowed).
    pub fn check(&self) -> Result<(), (&'static str, &'static str)> {
        let unit = |v: [f64; 3]| v.iter().all(|x| x.is_finite()) && Vector3::from(v).norm() > 1e-6;
        let m = &self.mapping;
        match m.kind {
            MappingKind::Orientation => {
                if !unit(m.arm_axis) {
                    return Err(("mapping.arm_axis", "a finite, non-zero vector"));
                }
                if !unit(m.up) {
                    return Err(("mapping.up", "a finite, non-zero vector"));
                }
                if m.abad.is_some() || m.fe.is_some() {
                    return Err(("mapping.kind", "\"axis\" when mapping.abad or mapping.fe is given"));
                }
            }
            MappingKind::Axis => {
                for (key, c) in [("mapping.abad", m.abad), ("mapping.fe", m.fe)] {
                    match c {
                        None => return Err((key, "given: kind = \"axis\" maps each joint to an Euler angle")),
                        Some(c) if !(c.sign == 1.0 || c.sign == -1.0) => {
                            return Err((key, "a table with sign = 1 or -1"));
                        }
                        Some(c) if !c.offset_rad.is_finite() => return Err((key, "a table with a finite offset_rad")),
                        Some(_) => {}
                    }
                }
            }
        }
        for (table, b) in self.boards() {
            if b.pumps.is_empty() {
                return Err((if table == "board" { "board.pumps" } else { "second_board.pumps" }, "at least one pump"));
            }
            if !(20..=5000).contains(&b.watchdog_ms) {
                return Err((
                    if table == "board" { "board.watchdog_ms" } else { "second_board.watchdog_ms" },
                    "between 20 and 5000",
                ));
            }
            if !(100..=60_000).contains(&b.handshake_ms) {
                return Err((
                    if table == "board" { "board.handshake_ms" } else { "second_board.handshake_ms" },
                    "between 100 and 60000",
                ));
            }
        }
        let pumps: usize = self.boards().map(|(_, b)| b.pumps.len()).sum();
        if self.pump_of_joint.iter().any(|&p| p >= pumps) {
            return Err(("pump_of_joint", "pump indices below the number of pumps on the boards"));
        }
        self.imu.check(["imu.silence_ms", "imu.configure.rate_hz", "imu.configure.outputs", "imu.configure.baud"])?;
        if let Some(second) = &self.second_imu {
            second.check([
                "second_imu.silence_ms",
                "second_imu.configure.rate_hz",
                "second_imu.configure.outputs",
                "second_imu.configure.baud",
            ])?;
        }
        if !(self.imu_agreement_rad.is_finite() && self.imu_agreement_rad > 0.0) {
            return Err(("imu_agreement_rad", "a finite number > 0"));
        }
        let sc = self.start_check;
        if !(sc.tolerance_rad.is_finite() && sc.tolerance_rad > 0.0) {
            return Err(("start_check.tolerance_rad", "a finite number > 0"));
        }
        if !(sc.hold_s.is_finite() && sc.hold_s >= 0.0) {
            return Err(("start_check.hold_s", "a finite number >= 0"));
        }
        if !(sc.timeout_s.is_finite() && sc.timeout_s > sc.hold_s && sc.timeout_s <= 3600.0) {
            return Err(("start_check.timeout_s", "more than start_check.hold_s and at most 3600"));
        }
        Ok(())
    }

    /// Why this rig cannot drive these joints, if it cannot. Its angles come from the
    /// shoulder kinematics of one IMU (or an axis mapping of its two joints) and its pumps
    /// by `pump_of_joint`, so today it drives the shoulder's joints only.
    pub fn check_joints(&self, joints: &[softtrack_api::JointSpec]) -> Result<(), String> {
        if softtrack_api::is_shoulder(joints) {
            return Ok(());
        }
        let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
        Err(format!(
            "the rig backend measures and drives the shoulder's joints {:?} only, in that order, not {names:?}",
            softtrack_api::SHOULDER
        ))
    }

    /// The boards, first then second, each with its table's name.
    pub fn boards(&self) -> impl Iterator<Item = (&'static str, &BoardConfig)> {
        std::iter::once(("board", &self.board)).chain(self.second_board.as_ref().map(|b| ("second_board", b)))
    }

    /// Open every port: the sensors are listened to first (nothing is driven yet), then each
    /// board must say what it is before it hears the safe state. `rate_hz` is the loop's.
    pub fn open(&self, rate_hz: f64) -> Result<Box<dyn Backend + Send>, BackendError> {
        let imu = self.imu.open("imu", rate_hz)?;
        let second = match &self.second_imu {
            Some(second) => Some(second.open("second_imu", rate_hz)?),
            None => None,
        };
        let mut boards = Vec::new();
        for (_, b) in self.boards() {
            let link = open_port(&b.port, b.baud)?;
            let handshake = Duration::from_millis(b.handshake_ms);
            let board: Box<dyn Board + Send> = match b.protocol {
                Protocol::Firmata => Box::new(FirmataBoard::new(link, b.pin_map()).on_port(&b.port, handshake)),
                Protocol::Line => Box::new(
                    LineBoard::new(link, Duration::from_millis(b.watchdog_ms), b.pumps.len(), b.valves.len())
                        .on_port(&b.port, handshake),
                ),
            };
            boards.push((board, b.pumps.len(), b.valves.len()));
        }
        let actuators = Actuators {
            pump_of_joint: self.pump_of_joint,
            pumps: self.boards().map(|(_, b)| b.pumps.len()).sum(),
            valves: self.boards().map(|(_, b)| b.valves.len()).sum(),
        };
        let sc = self.start_check;
        let start_check = StartCheck {
            tolerance_rad: sc.tolerance_rad,
            hold: Duration::from_secs_f64(sc.hold_s),
            timeout: Duration::from_secs_f64(sc.timeout_s),
        };
        let mut rig = Hardware::connect(
            imu,
            self.imu.limits(),
            Boards::new(boards),
            self.mapping.mapping(),
            actuators,
            start_check,
        )?;
        if let (Some(link), Some(second)) = (second, &self.second_imu) {
            rig = rig.with_second_imu(link, second.limits(), self.imu_agreement_rad);
        }
        Ok(Box::new(rig))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> HardwareConfig {
        toml::from_str(text).unwrap()
    }

    const PORTS: &str = "imu.port = \"/dev/a\"\nboard.port = \"/dev/b\"\n";

    #[test]
    fn defaults_are_firmata_on_two_pumps_with_the_orientation_mapping() {
        let c = parse(PORTS);
        assert_eq!(c.board.protocol, Protocol::Firmata);
        assert_eq!(c.board.pin_map().pumps, [9, 10]);
        assert!(matches!(c.mapping.mapping(), Mapping::Orientation(_)));
        assert_eq!(c.check(), Ok(()));
    }

    #[test]
    fn a_second_board_numbers_its_pumps_after_the_first() {
        let c = parse(&format!(
            "{PORTS}board.pumps = [9]\nboard.valves = [{{ pin = 7 }}]\nsecond_board = {{ port = \"/dev/c\", pumps = [5], valves = [{{ pin = 4 }}] }}\npump_of_joint = [0, 1]"
        ));
        assert_eq!(c.check(), Ok(()));
        assert_eq!(
            c.boards().map(|(t, b)| (t, b.pumps.clone())).collect::<Vec<_>>(),
            [("board", vec![9]), ("second_board", vec![5])]
        );
        let one = parse(&format!("{PORTS}board.pumps = [9]\npump_of_joint = [0, 1]"));
        assert_eq!(one.check().unwrap_err().0, "pump_of_joint");
    }

    #[test]
    fn imu_setup_sends_unlock_content_rate_and_save() {
        let c = parse(&format!("{PORTS}imu.configure = {{ rate_hz = 100, save = true }}"));
        assert_eq!(c.check(), Ok(()));
        let (setup, save) = c.imu.configure.unwrap().commands().unwrap();
        // Quaternion (bit 9) and angle (bit 3): 0x0208.
        assert_eq!(
            setup,
            [
                0xFF, 0xAA, 0x69, 0x88, 0xB5, // unlock
                0xFF, 0xAA, 0x02, 0x08, 0x02, // content
                0xFF, 0xAA, 0x03, 0x09, 0x00, // rate 100 Hz
            ]
        );
        assert_eq!(save, [0xFF, 0xAA, 0x69, 0x88, 0xB5, 0xFF, 0xAA, 0x00, 0x00, 0x00]);
        // A baud change comes last at the old rate; the save then goes at the new one.
        let fast = parse(&format!("{PORTS}imu.configure = {{ rate_hz = 200, baud = 230400 }}"));
        assert_eq!(fast.check(), Ok(()));
        let (setup, save) = fast.imu.configure.unwrap().commands().unwrap();
        assert_eq!(setup[setup.len() - 5..], [0xFF, 0xAA, 0x04, 0x07, 0x00]);
        assert!(save.is_empty());
        let bad_baud = parse(&format!("{PORTS}imu.configure = {{ rate_hz = 100, baud = 250000 }}"));
        assert_eq!(bad_baud.check().unwrap_err().0, "imu.configure.baud");
        let bad_rate = parse(&format!("{PORTS}imu.configure = {{ rate_hz = 150 }}"));
        assert_eq!(bad_rate.check().unwrap_err().0, "imu.configure.rate_hz");
        let no_quat = parse(&format!("{PORTS}imu.configure = {{ rate_hz = 100, outputs = [\"angle\"] }}"));
        assert_eq!(no_quat.check().unwrap_err().0, "imu.configure.outputs");
        // Quaternion and angle at 100 Hz need 22000 bit/s: not on a factory sensor's 9600.
        let slow_line = parse(&format!("{PORTS}imu.baud = 9600\nimu.configure = {{ rate_hz = 100 }}"));
        assert_eq!(slow_line.check().unwrap_err().0, "imu.configure.baud");
        let switched = parse(&format!("{PORTS}imu.baud = 9600\nimu.configure = {{ rate_hz = 100, baud = 115200 }}"));
        assert_eq!(switched.check(), Ok(()));
    }

    #[test]
    fn axis_mapping_needs_both_joints_and_a_unit_sign() {
        let c = parse(&format!(
            "{PORTS}mapping = {{ kind = \"axis\", abad = {{ axis = \"roll\", sign = -1 }}, fe = {{ axis = \"pitch\" }} }}"
        ));
        assert_eq!(c.check(), Ok(()));
        let Mapping::Axis(AxisMapping([a, f])) = c.mapping.mapping() else { panic!() };
        assert_eq!((a.axis, a.sign, f.axis, f.sign), (EulerAxis::Roll, -1.0, EulerAxis::Pitch, 1.0));
        let one = parse(&format!("{PORTS}mapping = {{ kind = \"axis\", abad = {{ axis = \"roll\" }} }}"));
        assert_eq!(one.check().unwrap_err().0, "mapping.fe");
        let sign = parse(&format!(
            "{PORTS}mapping = {{ kind = \"axis\", abad = {{ axis = \"roll\", sign = 2 }}, fe = {{ axis = \"yaw\" }} }}"
        ));
        assert_eq!(sign.check().unwrap_err().0, "mapping.abad");
        let mixed = parse(&format!("{PORTS}mapping = {{ abad = {{ axis = \"roll\" }} }}"));
        assert_eq!(mixed.check().unwrap_err().0, "mapping.kind");
    }
}
