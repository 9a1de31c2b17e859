//! The `[backend.hardware]` section of an experiment file, and opening the rig from it.

use std::time::Duration;

use nalgebra::{Unit, Vector3};
use serde::{Deserialize, Serialize};
use softtrack_api::{Backend, BackendError};

use crate::backend::{AnalogSensor, Hardware, ImuId, ImuLink, JointAngle, StartCheck, Wiring};
use crate::board::{Board, Boards, FirmataBoard, LineBoard, PinMap, ValvePin};
use crate::imu::ImuLimits;
use crate::kinematics::{AxisMap, EulerAxis, LinkAxis, OrientationMapping};
use crate::mocap::{BodyPlan, JointTruth, Mocap, StreamPlan, TruthPlan, Up};
use crate::{detect, witmotion};
use std::net::{Ipv4Addr, SocketAddrV4};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HardwareConfig {
    /// The IMU that paces the loop and gives the angles of the joints whose `angle` is the
    /// shoulder's kinematics or an Euler axis. Without one (every joint on an analog sensor
    /// or an IMU of `imus`), the host's clock paces the loop.
    pub imu: Option<ImuConfig>,
    /// More IMUs, by name (`[backend.hardware.imus.<name>]`): one on each link whose joint
    /// it measures (`angle = { kind = "imu", imu = "imus.<name>", ... }`), or on an inner
    /// link as the reference of the joints beyond it. Each is read on its own, never pacing
    /// the loop: a cycle takes each one's newest orientation.
    #[serde(default)]
    pub imus: std::collections::BTreeMap<String, ImuConfig>,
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
    /// More boards, by name (`[backend.hardware.boards.<name>]`), numbered after `board` and
    /// `second_board` in the order of their names.
    #[serde(default)]
    pub boards: std::collections::BTreeMap<String, BoardConfig>,
    /// How the IMU sits on the arm, for the shoulder's kinematics.
    #[serde(default)]
    pub mapping: MappingConfig,
    /// Per joint, by name: its pump, its valve and where its angle comes from. A joint not
    /// named here has the pump and valve of its place in the file (the first joint pump 0)
    /// and, for the shoulder's abad and fe, the shoulder's kinematics of the IMU.
    #[serde(default)]
    pub joints: std::collections::BTreeMap<String, JointHardware>,
    /// When a trial after the first may start: the arm back at the start, at rest.
    #[serde(default)]
    pub start_check: StartCheckConfig,
    /// Motion capture as ground truth: each joint's true angle from rigid bodies that
    /// OptiTrack Motive streams over NatNet, logged beside the measured one.
    pub truth: Option<TruthConfig>,
}

/// Motion capture as the rig's ground truth: OptiTrack Motive's rigid bodies, streamed over
/// NatNet (3.0 to 4.1) while the rig runs, or recorded as a take and aligned afterwards with
/// `softtrack truth`. Motive says at connect whether it streams by multicast or unicast.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TruthConfig {
    /// `natnet`: streamed by OptiTrack Motive while the rig runs; `take`: from a take Motive
    /// records, exported as CSV and given to `softtrack truth` after the run.
    pub kind: TruthKind,
    /// With `natnet`: Motive's address (its Local Interface in the streaming settings), with
    /// the command port if not 1510: "192.168.1.10" or "192.168.1.10:1510".
    pub server: Option<String>,
    /// This machine's address on the network to Motive: the interface that joins Motive's
    /// multicast group. Default: the system's choice.
    #[serde(default = "default_local")]
    pub local: String,
    /// Motive's Up Axis, in its streaming settings (or its CSV export's axis convention):
    /// `y` (Motive's default) or `z`.
    #[serde(default)]
    pub up: UpAxis,
    /// Whether losing the stream stops the trial (a sensor fault); by default it is a
    /// warning in the log, and the cycles without truth are counted.
    #[serde(default)]
    pub required: bool,
    /// No frame for this long is a lost stream, in ms.
    #[serde(default = "default_truth_silence_ms")]
    pub silence_ms: u64,
    /// A cycle whose truth has not come this long after it has none, in ms: motion capture
    /// reaches the host tens of ms after the exposure, and the log waits this long at most.
    #[serde(default = "default_latency_limit_ms")]
    pub latency_limit_ms: u64,
    /// The shoulder's bodies: its abad and fe from the upper arm's body in the torso's, by
    /// the same kinematics as the IMU. Other joints name their body in `joints.<name>.truth`.
    pub shoulder: Option<ShoulderBodies>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum TruthKind {
    Natnet,
    Take,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum UpAxis {
    #[default]
    Y,
    Z,
}

/// The shoulder's two rigid bodies in Motive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ShoulderBodies {
    /// The torso's body, made in Motive with the mannequin upright.
    pub torso: String,
    /// The upper arm's body.
    pub upper_arm: String,
    /// The body's axis along the upper arm, towards the elbow, in its frame.
    #[serde(default = "default_arm_axis")]
    pub arm_axis: [f64; 3],
}

fn default_local() -> String {
    "0.0.0.0".into()
}
fn default_truth_silence_ms() -> u64 {
    500
}
fn default_latency_limit_ms() -> u64 {
    250
}

/// A joint's truth: the rigid body on the link it turns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct JointTruthConfig {
    /// The body's name in Motive.
    pub body: String,
    /// The joint's axis in that body's frame; the angle grows as the body turns about it by
    /// the right-hand rule.
    pub axis: [f64; 3],
    /// `gravity` (the default: Motive's up), or the name of the body on the inner link.
    #[serde(default = "default_relative_to")]
    pub relative_to: String,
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

/// A joint's actuator and sensor on the rig.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct JointHardware {
    /// Its pump, numbered across the boards in order (the first board's pumps first).
    /// Default: the joint's place in the file, from 0.
    pub pump: Option<usize>,
    /// Its vent valve, numbered across the boards as the pumps are. Default: its pump's number.
    pub valve: Option<usize>,
    /// Where its angle comes from. Default, for the shoulder's abad and fe: `{ kind = "shoulder" }`.
    pub angle: Option<AngleConfig>,
    /// Its true angle, with `[backend.hardware.truth]`: the body on the link it turns.
    /// Default, for the shoulder's abad and fe: `truth.shoulder`'s bodies.
    pub truth: Option<JointTruthConfig>,
}

/// Where a joint's angle comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum AngleConfig {
    /// The shoulder's kinematics: abad and fe from the arm's direction as the IMU sees it
    /// (`mapping`), calibrated at each trial's start. Both shoulder joints, and only they.
    Shoulder,
    /// One Euler angle of the IMU, calibrated at each trial's start: one IMU gives up to
    /// three joints this way, each on its own axis.
    Axis {
        /// `roll`, `pitch` or `yaw`.
        axis: EulerAxisConfig,
        /// 1 or −1: whether the joint angle grows with that Euler angle or against it.
        #[serde(default = "default_sign")]
        sign: f64,
        /// Calibrated away at each trial's start; kept for rigs that log raw angles.
        #[serde(default)]
        offset_rad: f64,
    },
    /// One IMU on the link the joint turns: the angle is that IMU's turn about the joint's
    /// axis, fixed in its frame, calibrated at each trial's start. Against gravity, for a
    /// joint whose inner link stays put (the turn of gravity in the sensor's frame: the
    /// sensor's drifting heading does not matter, but an axis within 0.2 rad of the
    /// vertical cannot be measured); or against a reference IMU on the inner link (their
    /// relative turn: the inner link may move).
    Imu {
        /// The IMU's table: `imu` or `imus.<name>`.
        imu: String,
        /// The joint's axis in that IMU's frame, e.g. [0.0, 1.0, 0.0] for its y axis; the
        /// angle grows as the IMU turns about it by the right-hand rule.
        axis: [f64; 3],
        /// `gravity` (the default), or the table of the reference IMU on the inner link.
        #[serde(default = "default_relative_to")]
        relative_to: String,
    },
    /// An analog angle sensor (a potentiometer, a flex or bend sensor) on an analog channel
    /// of a line-protocol board, with a two-point calibration: the raw reading at two known
    /// angles. Absolute: not calibrated again at a trial's start. A reading of 0 or 1023,
    /// the rails, is a broken wire or a short: the trial stops.
    Analog {
        /// The board's table: `board` (the default) or `second_board`.
        #[serde(default = "default_analog_board")]
        board: String,
        /// The channel on that board, from 0 (A0 on the line-board firmware).
        channel: u8,
        /// Two raw readings, 1 to 1022 and different, ...
        raw: [u16; 2],
        /// ... and the angles in rad at which the sensor gives them.
        rad: [f64; 2],
    },
}

fn default_analog_board() -> String {
    "board".into()
}

fn default_relative_to() -> String {
    "gravity".into()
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
    /// The first field out of range, as its key under `backend.hardware` (this IMU's
    /// `table`, e.g. `imu` or `imus.palm`) and what is allowed.
    fn check(&self, table: &str) -> Result<(), (String, &'static str)> {
        let key = |field: &str| format!("{table}.{field}");
        if self.silence_ms == 0 {
            return Err((key("silence_ms"), "more than 0"));
        }
        if let Some(setup) = &self.configure {
            if witmotion::rate_code(setup.rate_hz).is_none() {
                return Err((key("configure.rate_hz"), "one of 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200"));
            }
            if !setup.outputs.contains(&ImuOutput::Quaternion) {
                return Err((key("configure.outputs"), "a list that includes \"quaternion\""));
            }
            if setup.baud.is_some_and(|b| witmotion::baud_code(b).is_none()) {
                return Err((
                    key("configure.baud"),
                    "one of 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600",
                ));
            }
            // What does not fit on the line, the sensor does not send: the loop would run slow.
            let baud = setup.baud.unwrap_or(self.baud);
            if detect::bits_per_s(setup.outputs.len(), setup.rate_hz) > f64::from(baud) {
                return Err((
                    key("configure.baud"),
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
    /// `table` is `imu`, `second_imu` or `imus.<name>`, for messages.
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
                    // Found: listen longer at this baud for the rate the message gives.
                    let longer = detect::listen(imu, b, detect::LISTEN_FOR_RATE).ok().filter(detect::Heard::valid);
                    found = Some(longer.unwrap_or(h));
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
            // The IMU that paces the loop sets its rate; any other one is read at the loop's
            // rate, which a slower one would not keep up with.
            let role = if table == "imu" { "it paces the loop" } else { "each cycle reads its newest" };
            return refuse(format!(
                "the sensor sends quaternions at {q:.0} Hz, far from trial.rate_hz = {rate_hz}, and {role}{fits}. \
                 Set:\n    {line}"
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
pub enum EulerAxisConfig {
    Roll,
    Pitch,
    Yaw,
}

fn default_sign() -> f64 {
    1.0
}

/// How the IMU sits on the arm, for the shoulder's kinematics; calibrated each trial.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MappingConfig {
    /// The sensor axis along the upper arm, towards the elbow.
    #[serde(default = "default_arm_axis")]
    pub arm_axis: [f64; 3],
    /// "Up" in the shoulder frame (−x: the arm hangs along +x at θ = 0).
    #[serde(default = "default_up")]
    pub up: [f64; 3],
}

fn default_arm_axis() -> [f64; 3] {
    [1.0, 0.0, 0.0]
}
fn default_up() -> [f64; 3] {
    [-1.0, 0.0, 0.0]
}

impl Default for MappingConfig {
    fn default() -> Self {
        MappingConfig { arm_axis: default_arm_axis(), up: default_up() }
    }
}

impl MappingConfig {
    fn mapping(&self) -> OrientationMapping {
        OrientationMapping {
            arm_axis: Unit::new_normalize(Vector3::from(self.arm_axis)),
            up: Unit::new_normalize(Vector3::from(self.up)),
        }
    }
}

impl HardwareConfig {
    /// The first field out of range, as (key under `backend.hardware`, what is allowed).
    pub fn check(&self) -> Result<(), (String, &'static str)> {
        self.check_fields().map_err(|(key, allowed)| (key.into_owned(), allowed))
    }

    fn check_fields(&self) -> Result<(), (std::borrow::Cow<'static, str>, &'static str)> {
        let unit = |v: [f64; 3]| v.iter().all(|x| x.is_finite()) && Vector3::from(v).norm() > 1e-6;
        if !unit(self.mapping.arm_axis) {
            return Err(("mapping.arm_axis".into(), "a finite, non-zero vector"));
        }
        if !unit(self.mapping.up) {
            return Err(("mapping.up".into(), "a finite, non-zero vector"));
        }
        for (table, b) in self.boards() {
            let key = |field: &str| format!("{table}.{field}").into();
            if b.pumps.is_empty() {
                return Err((key("pumps"), "at least one pump"));
            }
            if !(20..=5000).contains(&b.watchdog_ms) {
                return Err((key("watchdog_ms"), "between 20 and 5000"));
            }
            if !(100..=60_000).contains(&b.handshake_ms) {
                return Err((key("handshake_ms"), "between 100 and 60000"));
            }
        }
        if let Some(name) = self.boards.keys().find(|n| softtrack_api::check_joint_name(n).is_err()) {
            return Err((format!("boards.{name}").into(), "named with a letter, then letters, digits or _"));
        }
        let owned = |(k, why): (String, &'static str)| (std::borrow::Cow::Owned(k), why);
        if let Some(imu) = &self.imu {
            imu.check("imu").map_err(owned)?;
        }
        if let Some(second) = &self.second_imu {
            if self.imu.is_none() {
                return Err(("second_imu".into(), "given with an imu: it cross-checks the first one"));
            }
            second.check("second_imu").map_err(owned)?;
        }
        for (name, imu) in &self.imus {
            if softtrack_api::check_joint_name(name).is_err() {
                return Err((format!("imus.{name}").into(), "named with a letter, then letters, digits or _"));
            }
            imu.check(&format!("imus.{name}")).map_err(owned)?;
        }
        if !(self.imu_agreement_rad.is_finite() && self.imu_agreement_rad > 0.0) {
            return Err(("imu_agreement_rad".into(), "a finite number > 0"));
        }
        let sc = self.start_check;
        if !(sc.tolerance_rad.is_finite() && sc.tolerance_rad > 0.0) {
            return Err(("start_check.tolerance_rad".into(), "a finite number > 0"));
        }
        if !(sc.hold_s.is_finite() && sc.hold_s >= 0.0) {
            return Err(("start_check.hold_s".into(), "a finite number >= 0"));
        }
        if !(sc.timeout_s.is_finite() && sc.timeout_s > sc.hold_s && sc.timeout_s <= 3600.0) {
            return Err(("start_check.timeout_s".into(), "more than start_check.hold_s and at most 3600"));
        }
        Ok(())
    }

    /// Why this rig cannot drive these joints, if it cannot, as (key under
    /// `backend.hardware`, why).
    pub fn check_joints(&self, joints: &[softtrack_api::JointSpec]) -> Result<(), (String, String)> {
        self.wiring(joints)?;
        self.truth_plan(joints).map(drop)
    }

    /// The motion capture's plan, checked, if the rig has one: the server, the bodies, and
    /// each joint's truth.
    pub fn truth_plan(&self, joints: &[softtrack_api::JointSpec]) -> Result<Option<TruthPlan>, (String, String)> {
        let Some(t) = &self.truth else {
            if let Some(j) = joints.iter().find(|j| self.joints.get(&j.name).is_some_and(|h| h.truth.is_some())) {
                return Err((
                    format!("joints.{}.truth", j.name),
                    "needs [backend.hardware.truth]: where the motion capture comes from".into(),
                ));
            }
            return Ok(None);
        };
        let bad = |key: &str, why: &str| Err((format!("truth.{key}"), why.to_string()));
        let stream = match (t.kind, &t.server) {
            (TruthKind::Take, Some(_)) => {
                return bad(
                    "server",
                    "is for kind = \"natnet\": a take is aligned after the run, by `softtrack truth`",
                );
            }
            (TruthKind::Take, None) => None,
            (TruthKind::Natnet, None) => {
                return bad("server", "is missing: kind = \"natnet\" needs Motive's address, as \"192.168.1.10\"");
            }
            (TruthKind::Natnet, Some(server)) => {
                let server = match server.parse::<SocketAddrV4>() {
                    Ok(at) => at,
                    Err(_) => match server.parse::<Ipv4Addr>() {
                        Ok(ip) => SocketAddrV4::new(ip, crate::natnet::COMMAND_PORT),
                        Err(_) => {
                            return bad(
                                "server",
                                "must be an IPv4 address, as \"192.168.1.10\" or \"192.168.1.10:1510\"",
                            );
                        }
                    },
                };
                let Ok(local) = t.local.parse::<Ipv4Addr>() else {
                    return bad(
                        "local",
                        "must be this machine's IPv4 address on the network to Motive, as \"192.168.1.20\"",
                    );
                };
                if !(1..=60_000).contains(&t.silence_ms) {
                    return bad("silence_ms", "must be between 1 and 60000");
                }
                if !(1..=2_000).contains(&t.latency_limit_ms) {
                    return bad("latency_limit_ms", "must be between 1 and 2000");
                }
                Some(StreamPlan {
                    server,
                    local,
                    required: t.required,
                    silence: Duration::from_millis(t.silence_ms),
                    latency_limit: Duration::from_millis(t.latency_limit_ms),
                })
            }
        };
        let unit = |v: [f64; 3]| v.iter().all(|x| x.is_finite()) && Vector3::from(v).norm() > 1e-6;
        let mut bodies: Vec<String> = Vec::new();
        let mut slot = |name: &str| match bodies.iter().position(|b| b == name) {
            Some(k) => k,
            None => {
                bodies.push(name.to_string());
                bodies.len() - 1
            }
        };
        let shoulder = softtrack_api::is_shoulder(joints);
        let mut plan_joints = Vec::with_capacity(joints.len());
        for (i, j) in joints.iter().enumerate() {
            let given = self.joints.get(&j.name).and_then(|h| h.truth.clone());
            let truth = match (given, &t.shoulder) {
                (Some(g), _) => {
                    let key = format!("joints.{}.truth", j.name);
                    if !unit(g.axis) {
                        return Err((format!("{key}.axis"), "must be a finite, non-zero vector".into()));
                    }
                    if g.relative_to == g.body {
                        return Err((
                            format!("{key}.relative_to"),
                            "names the joint's own body: name the body on the inner link, or gravity".into(),
                        ));
                    }
                    let reference = (g.relative_to != "gravity").then(|| slot(&g.relative_to));
                    JointTruth::Link {
                        body: slot(&g.body),
                        link: LinkAxis { axis: Unit::new_normalize(Vector3::from(g.axis)) },
                        reference,
                    }
                }
                (None, Some(s)) if shoulder => {
                    if !unit(s.arm_axis) {
                        return bad("shoulder.arm_axis", "must be a finite, non-zero vector");
                    }
                    let mapping = OrientationMapping {
                        arm_axis: Unit::new_normalize(Vector3::from(s.arm_axis)),
                        up: self.mapping.mapping().up,
                    };
                    JointTruth::Shoulder { joint: i, torso: slot(&s.torso), upper_arm: slot(&s.upper_arm), mapping }
                }
                (None, _) => {
                    return Err((
                        format!("joints.{}", j.name),
                        format!(
                            "has no truth, and [backend.hardware.truth] needs one for every joint: joints.{}.truth = {{ body = \"<its body in Motive>\", axis = [0.0, 0.0, 1.0] }}{}",
                            j.name,
                            if shoulder {
                                ", or truth.shoulder = { torso = \"torso\", upper_arm = \"upper_arm\" }"
                            } else {
                                ""
                            }
                        ),
                    ));
                }
            };
            plan_joints.push(truth);
        }
        Ok(Some(TruthPlan {
            stream,
            bodies: BodyPlan {
                up: match t.up {
                    UpAxis::Y => Up::Y,
                    UpAxis::Z => Up::Z,
                },
                bodies,
                joints: plan_joints,
            },
        }))
    }

    /// Each joint's pump, valve and angle source, in the experiment's order, checked: every
    /// pump, valve and sensor exists and serves one joint, and every angle has what it needs.
    pub fn wiring(&self, joints: &[softtrack_api::JointSpec]) -> Result<Vec<Wiring>, (String, String)> {
        let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
        if let Some(other) = self.joints.keys().find(|k| !names.contains(&k.as_str())) {
            return Err((
                format!("joints.{other}"),
                format!("is not a joint of the experiment, whose joints are {names:?}"),
            ));
        }
        let boards: Vec<(String, &BoardConfig)> = self.boards().collect();
        let pumps: usize = boards.iter().map(|(_, b)| b.pumps.len()).sum();
        let valves: usize = boards.iter().map(|(_, b)| b.valves.len()).sum();
        // Which board and pin a pump or valve number is, for messages.
        let place = |n: usize, of: fn(&BoardConfig) -> Vec<u8>| {
            let mut first = 0;
            for (table, b) in &boards {
                let pins = of(b);
                if n < first + pins.len() {
                    return match b.protocol {
                        Protocol::Firmata => format!("{table} pin {}", pins[n - first]),
                        Protocol::Line => format!("{table} number {}", n - first),
                    };
                }
                first += pins.len();
            }
            String::new()
        };
        let pump_pins = |b: &BoardConfig| b.pumps.clone();
        let valve_pins = |b: &BoardConfig| b.valves.iter().map(|v| v.pin).collect();
        let shoulder = softtrack_api::is_shoulder(joints);
        let mut wiring: Vec<Wiring> = Vec::with_capacity(joints.len());
        let mut axes_used: Vec<(EulerAxis, &str)> = Vec::new();
        for (i, name) in names.iter().enumerate() {
            let given = self.joints.get(*name).cloned().unwrap_or_default();
            let key = |k: &str| format!("joints.{name}.{k}");
            // A number past the boards' outputs: at the joint's key if it gave one, else at
            // the boards' list, which is then too short for the default.
            let within = |what: &str, n: usize, count: usize, given: bool| -> Result<usize, (String, String)> {
                if n < count {
                    return Ok(n);
                }
                Err(if given {
                    (key(what), format!("is beyond the {count} {what}(s) of the boards (numbered from 0 across them)"))
                } else {
                    (
                        format!("board.{what}s"),
                        format!(
                            "gives {count} {what}(s) across the boards, but joint {name}, the {}th in the file, needs \
                             {what} {n} by default: add one, or set joints.{name}.{what}",
                            i + 1
                        ),
                    )
                })
            };
            let pump = within("pump", given.pump.unwrap_or(i), pumps, given.pump.is_some())?;
            let valve = within("valve", given.valve.unwrap_or(pump), valves, given.valve.is_some())?;
            if let Some(other) = wiring.iter().zip(&names).find(|(w, _)| w.pump == pump).map(|(_, n)| n) {
                return Err((
                    key("pump"),
                    format!(
                        "is pump {pump} ({}), which already drives joint {other}: each joint needs a pump of its own",
                        place(pump, pump_pins)
                    ),
                ));
            }
            if let Some(other) = wiring.iter().zip(&names).find(|(w, _)| w.valve == valve).map(|(_, n)| n) {
                return Err((
                    key("valve"),
                    format!(
                        "is valve {valve} ({}), which already vents joint {other}: each joint needs a valve of its own",
                        place(valve, valve_pins)
                    ),
                ));
            }
            let needs_imu = |what: &str| -> Result<(), (String, String)> {
                if self.imu.is_none() {
                    return Err((key("angle"), format!("is {what}, which needs backend.hardware.imu")));
                }
                Ok(())
            };
            let angle = match given.angle {
                None if shoulder => {
                    needs_imu("the shoulder's kinematics (the default for abad and fe)")?;
                    JointAngle::Shoulder(i)
                }
                None => {
                    return Err((
                        format!("joints.{name}"),
                        format!(
                            "needs an angle source: joints.{name}.angle = {{ kind = \"analog\", channel = 0, raw = [100, 900], rad = [0.0, 1.5] }}, or {{ kind = \"axis\", axis = \"roll\" }} for one Euler angle of the IMU"
                        ),
                    ));
                }
                Some(AngleConfig::Shoulder) => {
                    if !shoulder {
                        return Err((
                            key("angle"),
                            format!(
                                "is the shoulder's kinematics, which gives the joints {:?} together, in that order; these joints are {names:?}",
                                softtrack_api::SHOULDER
                            ),
                        ));
                    }
                    needs_imu("the shoulder's kinematics")?;
                    JointAngle::Shoulder(i)
                }
                Some(AngleConfig::Axis { axis, sign, offset_rad }) => {
                    needs_imu("an Euler angle of the IMU")?;
                    if !(sign == 1.0 || sign == -1.0) {
                        return Err((key("angle.sign"), "must be 1 or -1".into()));
                    }
                    if !offset_rad.is_finite() {
                        return Err((key("angle.offset_rad"), "must be finite".into()));
                    }
                    let axis = match axis {
                        EulerAxisConfig::Roll => EulerAxis::Roll,
                        EulerAxisConfig::Pitch => EulerAxis::Pitch,
                        EulerAxisConfig::Yaw => EulerAxis::Yaw,
                    };
                    if let Some((_, other)) = axes_used.iter().find(|(a, _)| *a == axis) {
                        return Err((
                            key("angle.axis"),
                            format!(
                                "is {axis:?}, which already gives joint {other}: one IMU gives each Euler angle to one joint"
                            ),
                        ));
                    }
                    axes_used.push((axis, name));
                    JointAngle::Axis(AxisMap { axis, sign, offset_rad })
                }
                Some(AngleConfig::Imu { imu, axis, relative_to }) => {
                    let id = |table: &str, field: &str| -> Result<ImuId, (String, String)> {
                        if table == "imu" && self.imu.is_some() {
                            return Ok(ImuId::Pacing);
                        }
                        if let Some(at) =
                            table.strip_prefix("imus.").and_then(|n| self.imus.keys().position(|k| k == n))
                        {
                            return Ok(ImuId::Named(at));
                        }
                        let tables: Vec<String> = self
                            .imu
                            .iter()
                            .map(|_| "imu".to_string())
                            .chain(self.imus.keys().map(|n| format!("imus.{n}")))
                            .collect();
                        Err((key(field), format!("is {table:?}, which is not one of the rig's IMUs {tables:?}")))
                    };
                    let at = id(&imu, "angle.imu")?;
                    let reference =
                        if relative_to == "gravity" { None } else { Some(id(&relative_to, "angle.relative_to")?) };
                    if reference == Some(at) {
                        return Err((
                            key("angle.relative_to"),
                            format!(
                                "is {relative_to:?}, the joint's own IMU: give \"gravity\", or the IMU on the link the joint turns against"
                            ),
                        ));
                    }
                    if !(axis.iter().all(|x| x.is_finite()) && Vector3::from(axis).norm() > 1e-6) {
                        return Err((key("angle.axis"), "must be a finite, non-zero vector".into()));
                    }
                    if let Some(other) = wiring
                        .iter()
                        .zip(&names)
                        .find(|(w, _)| matches!(&w.angle, JointAngle::Imu(l) if l.imu == at))
                        .map(|(_, n)| n)
                    {
                        return Err((
                            key("angle.imu"),
                            format!(
                                "is {imu:?}, which already measures joint {other}: an IMU on a link measures the one joint that turns that link"
                            ),
                        ));
                    }
                    JointAngle::Imu(ImuLink {
                        imu: at,
                        link: LinkAxis { axis: Unit::new_normalize(Vector3::from(axis)) },
                        reference,
                    })
                }
                Some(AngleConfig::Analog { board, channel, raw, rad }) => {
                    let Some(at) = boards.iter().position(|(t, _)| *t == board) else {
                        let tables: Vec<&str> = boards.iter().map(|(t, _)| t.as_str()).collect();
                        return Err((
                            key("angle.board"),
                            format!("is {board:?}, which is not one of the rig's boards {tables:?}"),
                        ));
                    };
                    if boards[at].1.protocol != Protocol::Line {
                        return Err((
                            key("angle.board"),
                            format!(
                                "is {board:?}, which speaks Firmata: analog sensors are read by a line-protocol board"
                            ),
                        ));
                    }
                    if usize::from(channel) >= crate::line::MAX_ADC {
                        return Err((key("angle.channel"), format!("must be below {}", crate::line::MAX_ADC)));
                    }
                    if let Some(other) = wiring.iter().zip(&names).find(|(w, _)| matches!(&w.angle, JointAngle::Analog(a) if a.board == at && a.channel == usize::from(channel))).map(|(_, n)| n) {
                        return Err((key("angle.channel"), format!("is channel {channel} of {board}, which already gives joint {other}")));
                    }
                    if raw.iter().any(|&r| !(1..crate::line::ADC_MAX).contains(&r)) || raw[0] == raw[1] {
                        return Err((
                            key("angle.raw"),
                            format!(
                                "must be two different readings from 1 to {} (0 and {} are the rails: a broken wire or a short)",
                                crate::line::ADC_MAX - 1,
                                crate::line::ADC_MAX
                            ),
                        ));
                    }
                    if !(rad.iter().all(|r| r.is_finite()) && rad[0] != rad[1]) {
                        return Err((key("angle.rad"), "must be two different finite angles".into()));
                    }
                    JointAngle::Analog(AnalogSensor {
                        board: at,
                        channel: usize::from(channel),
                        raw: raw.map(f64::from),
                        rad,
                    })
                }
            };
            wiring.push(Wiring { pump, valve, angle });
        }
        // The shoulder's kinematics gives both of its joints or neither.
        let kinematic = wiring.iter().filter(|w| matches!(w.angle, JointAngle::Shoulder(_))).count();
        if kinematic == 1 {
            let (name, _) =
                names.iter().zip(&wiring).find(|(_, w)| matches!(w.angle, JointAngle::Shoulder(_))).expect("one");
            return Err((format!("joints.{name}.angle"), "is the shoulder's kinematics, which gives abad and fe together: give the other one its kinematics too, or both another source".into()));
        }
        // The pacing IMU measures either the shoulder's or its Euler angles' joints, or one
        // link's joint.
        let whole =
            names.iter().zip(&wiring).find(|(_, w)| matches!(w.angle, JointAngle::Shoulder(_) | JointAngle::Axis(_)));
        if let (Some((by, _)), Some((name, _))) = (
            whole,
            names.iter().zip(&wiring).find(|(_, w)| matches!(&w.angle, JointAngle::Imu(l) if l.imu == ImuId::Pacing)),
        ) {
            return Err((
                format!("joints.{name}.angle.imu"),
                format!(
                    "is \"imu\", which already measures joint {by}: an IMU on a link measures the one joint that turns that link"
                ),
            ));
        }
        // References lead inwards, link by link, to gravity or to an IMU no joint turns.
        let measured_by = |id: ImuId| {
            wiring.iter().find_map(|w| match w.angle {
                JointAngle::Imu(l) if l.imu == id => Some(l.reference),
                _ => None,
            })
        };
        for (name, w) in names.iter().zip(&wiring) {
            let JointAngle::Imu(l) = w.angle else { continue };
            let mut inner = l.reference;
            for _ in 0..wiring.len() {
                inner = match inner {
                    Some(id) if id == l.imu => {
                        return Err((
                            format!("joints.{name}.angle.relative_to"),
                            "leads, reference by reference, back to the joint's own IMU: each reference is an IMU on an inner link".into(),
                        ));
                    }
                    Some(id) => measured_by(id).flatten(),
                    None => break,
                };
            }
        }
        for (at, imu) in self.imus.keys().enumerate() {
            let id = Some(ImuId::Named(at));
            if !wiring.iter().any(|w| matches!(&w.angle, JointAngle::Imu(l) if Some(l.imu) == id || l.reference == id))
            {
                return Err((
                    format!("imus.{imu}"),
                    "measures no joint and is no joint's reference: measure a joint with it (joints.<name>.angle = { kind = \"imu\", ... }), or remove it".into(),
                ));
            }
        }
        if self.second_imu.is_some() && wiring.iter().any(|w| !matches!(w.angle, JointAngle::Shoulder(_))) {
            return Err((
                "second_imu".into(),
                "cross-checks the shoulder's kinematics, which every joint must then use".into(),
            ));
        }
        Ok(wiring)
    }

    /// The boards in the order their pumps, valves and numbers go: `board`, `second_board`,
    /// then `boards.<name>` by name; each with its table under `backend.hardware`.
    pub fn boards(&self) -> impl Iterator<Item = (String, &BoardConfig)> {
        std::iter::once(("board".to_string(), &self.board))
            .chain(self.second_board.as_ref().map(|b| ("second_board".to_string(), b)))
            .chain(self.boards.iter().map(|(name, b)| (format!("boards.{name}"), b)))
    }

    /// Open every port: the sensors are listened to first (nothing is driven yet), then each
    /// board must say what it is before it hears the safe state. `rate_hz` is the loop's.
    pub fn open(
        &self,
        joints: &[softtrack_api::JointSpec],
        rate_hz: f64,
    ) -> Result<Box<dyn Backend + Send>, BackendError> {
        let located = |(key, why): (String, String)| BackendError::Open(format!("backend.hardware.{key} {why}"));
        let wiring = self.wiring(joints).map_err(located)?;
        // Motive first: it only listens, and a wrong address is told before the boards'
        // handshakes take their seconds.
        let mocap = match self.truth_plan(joints).map_err(located)? {
            Some(TruthPlan { stream: Some(stream), bodies }) => Some(
                Mocap::connect(stream, bodies)
                    .map_err(|e| BackendError::Open(format!("backend.hardware.truth: {e}")))?,
            ),
            // A take's truth comes after the run.
            Some(TruthPlan { stream: None, .. }) | None => None,
        };
        let imu = match &self.imu {
            Some(imu) => Some((imu.open("imu", rate_hz)?, imu.limits())),
            None => None,
        };
        let second = match &self.second_imu {
            Some(second) => Some(second.open("second_imu", rate_hz)?),
            None => None,
        };
        let mut named = Vec::with_capacity(self.imus.len());
        for (name, imu) in &self.imus {
            let table = format!("imus.{name}");
            named.push((imu.open(&table, rate_hz)?, imu.limits(), table));
        }
        let mut boards = Vec::new();
        for (at, (_, b)) in self.boards().enumerate() {
            let link = open_port(&b.port, b.baud)?;
            let handshake = Duration::from_millis(b.handshake_ms);
            // The channels its joints read: its HELLO must have at least that many.
            let channels = wiring
                .iter()
                .filter_map(|w| match &w.angle {
                    JointAngle::Analog(a) if a.board == at => Some(a.channel + 1),
                    _ => None,
                })
                .max()
                .unwrap_or(0);
            let board: Box<dyn Board + Send> = match b.protocol {
                Protocol::Firmata => Box::new(FirmataBoard::new(link, b.pin_map()).on_port(&b.port, handshake)),
                Protocol::Line => Box::new(
                    LineBoard::new(link, Duration::from_millis(b.watchdog_ms), b.pumps.len(), b.valves.len())
                        .reading(channels)
                        .on_port(&b.port, handshake),
                ),
            };
            boards.push((board, b.pumps.len(), b.valves.len()));
        }
        let sc = self.start_check;
        let start_check = StartCheck {
            tolerance_rad: sc.tolerance_rad,
            hold: Duration::from_secs_f64(sc.hold_s),
            timeout: Duration::from_secs_f64(sc.timeout_s),
        };
        let pumps = self.boards().map(|(_, b)| b.pumps.len()).sum();
        let valves = self.boards().map(|(_, b)| b.valves.len()).sum();
        let mut rig = Hardware::connect(
            imu,
            Boards::new(boards),
            self.mapping.mapping(),
            wiring,
            (pumps, valves),
            Duration::from_secs_f64(1.0 / rate_hz),
            start_check,
        )?;
        if let (Some(link), Some(second)) = (second, &self.second_imu) {
            rig = rig.with_second_imu(link, second.limits(), self.imu_agreement_rad);
        }
        for (link, limits, table) in named {
            rig = rig.with_link_imu(table, link, limits);
        }
        if let Some(mocap) = mocap {
            rig = rig.with_truth(mocap);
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
        assert_eq!(c.mapping.mapping(), OrientationMapping::default());
        assert_eq!(c.check(), Ok(()));
    }

    #[test]
    fn a_second_board_numbers_its_pumps_after_the_first() {
        let c = parse(&format!(
            "{PORTS}board.pumps = [9]\nboard.valves = [{{ pin = 7 }}]\nsecond_board = {{ port = \"/dev/c\", pumps = [5], valves = [{{ pin = 4 }}] }}"
        ));
        assert_eq!(c.check(), Ok(()));
        assert_eq!(
            c.boards().map(|(t, b)| (t, b.pumps.clone())).collect::<Vec<_>>(),
            [("board".to_string(), vec![9]), ("second_board".to_string(), vec![5])]
        );
        let one = parse(&format!("{PORTS}board.pumps = [9]\nboard.valves = [{{ pin = 7 }}]"));
        assert_eq!(one.wiring(&robot(&["abad", "fe"])).unwrap_err().0, "board.pumps");
    }

    /// Any number of boards: more under `boards.<name>`, numbered after the first two in the
    /// order of their names, each a place for pumps, valves and analog sensors.
    #[test]
    fn more_boards_by_name_number_their_pumps_after_the_first_two() {
        let line =
            |port: &str| format!("{{ protocol = \"line\", port = \"{port}\", pumps = [0], valves = [{{ pin = 0 }}] }}");
        let text = format!(
            "board = {}\nsecond_board = {}\nboards.palm = {}\nboards.wrist = {}\n\
             joints.a.angle = {{ kind = \"analog\", board = \"boards.wrist\", channel = 0, raw = [100, 900], rad = [0, 1] }}\n\
             joints.b.angle = {{ kind = \"analog\", channel = 0, raw = [100, 900], rad = [0, 1] }}\n\
             joints.c.angle = {{ kind = \"analog\", board = \"boards.palm\", channel = 3, raw = [100, 900], rad = [0, 1] }}\n\
             joints.a.pump = 3\njoints.b.pump = 0\njoints.c.pump = 2\n",
            line("/dev/a"),
            line("/dev/b"),
            line("/dev/c"),
            line("/dev/d")
        );
        let c = parse(&text);
        assert_eq!(c.check(), Ok(()));
        let tables: Vec<String> = c.boards().map(|(t, _)| t).collect();
        assert_eq!(tables, ["board", "second_board", "boards.palm", "boards.wrist"]);
        let w = c.wiring(&robot(&["a", "b", "c"])).unwrap();
        assert_eq!(w.iter().map(|w| w.pump).collect::<Vec<_>>(), [3, 0, 2]);
        assert!(matches!(w[0].angle, JointAngle::Analog(s) if s.board == 3 && s.channel == 0));
        assert!(matches!(w[2].angle, JointAngle::Analog(s) if s.board == 2 && s.channel == 3));
        let twice = text.replace("joints.c.pump = 2", "joints.c.pump = 3");
        assert_eq!(
            c_wiring_error(&twice),
            "is pump 3 (boards.wrist number 0), which already drives joint a: each joint needs a pump of its own"
        );
        let bad = parse(&text.replace("boards.palm", "boards.2nd"));
        assert_eq!(bad.check().unwrap_err().0, "boards.2nd");
    }

    fn c_wiring_error(text: &str) -> String {
        wiring_error(text, &["a", "b", "c"]).1
    }

    #[test]
    fn imu_setup_sends_unlock_content_rate_and_save() {
        let c = parse(&format!("{PORTS}imu.configure = {{ rate_hz = 100, save = true }}"));
        assert_eq!(c.check(), Ok(()));
        let (setup, save) = c.imu.unwrap().configure.unwrap().commands().unwrap();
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
        let (setup, save) = fast.imu.unwrap().configure.unwrap().commands().unwrap();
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

    fn robot(names: &[&str]) -> Vec<softtrack_api::JointSpec> {
        let model = softtrack_api::JointModel { gamma0: 1e-3, gamma1: 0.5, gamma2: 0.1, min_rad: 0.0, max_rad: 1.5 };
        names.iter().map(|n| softtrack_api::JointSpec { name: n.to_string(), model }).collect()
    }

    fn wiring_error(text: &str, names: &[&str]) -> (String, String) {
        parse(text).wiring(&robot(names)).unwrap_err()
    }

    #[test]
    fn the_shoulder_by_default_is_pumps_0_and_1_and_its_kinematics() {
        let w = parse(PORTS).wiring(&robot(&["abad", "fe"])).unwrap();
        assert_eq!(
            w.iter().map(|w| (w.pump, w.valve, w.angle)).collect::<Vec<_>>(),
            [(0, 0, JointAngle::Shoulder(0)), (1, 1, JointAngle::Shoulder(1))]
        );
        // Any other robot names its angle sources.
        let (key, why) = wiring_error(PORTS, &["knee"]);
        assert_eq!(key, "joints.knee");
        assert!(why.starts_with("needs an angle source"), "{why}");
    }

    #[test]
    fn one_imu_gives_up_to_three_joints_one_euler_angle_each() {
        let text = format!(
            "{PORTS}board.pumps = [3, 5, 6]\nboard.valves = [{{ pin = 2 }}, {{ pin = 4 }}, {{ pin = 7 }}]\n\
             joints.a.angle = {{ kind = \"axis\", axis = \"roll\", sign = -1 }}\n\
             joints.b.angle = {{ kind = \"axis\", axis = \"pitch\" }}\n\
             joints.c.angle = {{ kind = \"axis\", axis = \"yaw\" }}\n"
        );
        let w = parse(&text).wiring(&robot(&["a", "b", "c"])).unwrap();
        assert!(matches!(w[0].angle, JointAngle::Axis(m) if m.axis == EulerAxis::Roll && m.sign == -1.0));
        assert_eq!(w.iter().map(|w| w.pump).collect::<Vec<_>>(), [0, 1, 2]);
        let twice = text.replace("axis = \"yaw\"", "axis = \"roll\"");
        assert_eq!(wiring_error(&twice, &["a", "b", "c"]).0, "joints.c.angle.axis");
        let sign = text.replace("sign = -1", "sign = 2");
        assert_eq!(wiring_error(&sign, &["a", "b", "c"]).0, "joints.a.angle.sign");
        let no_imu = text.replace("imu.port = \"/dev/a\"\n", "");
        assert_eq!(
            wiring_error(&no_imu, &["a", "b", "c"]),
            ("joints.a.angle".into(), "is an Euler angle of the IMU, which needs backend.hardware.imu".into())
        );
    }

    #[test]
    fn each_link_imu_measures_one_joint_against_gravity_or_an_inner_imu() {
        let text = format!(
            "{PORTS}board.pumps = [3, 5, 6]\nboard.valves = [{{ pin = 2 }}, {{ pin = 4 }}, {{ pin = 7 }}]\n\
             imus.upper = {{ port = \"/dev/u\" }}\nimus.fore = {{ port = \"/dev/f\" }}\n\
             joints.a.angle = {{ kind = \"imu\", imu = \"imus.upper\", axis = [0.0, 2.0, 0.0] }}\n\
             joints.b.angle = {{ kind = \"imu\", imu = \"imus.fore\", axis = [0.0, 0.0, 1.0], relative_to = \"imus.upper\" }}\n\
             joints.c.angle = {{ kind = \"axis\", axis = \"roll\" }}\n"
        );
        let names = ["a", "b", "c"];
        let w = parse(&text).wiring(&robot(&names)).unwrap();
        // Named IMUs are numbered in the order of their names: fore 0, upper 1.
        let JointAngle::Imu(a) = w[0].angle else { panic!("{w:?}") };
        assert_eq!((a.imu, a.reference, a.link.axis.into_inner()), (ImuId::Named(1), None, Vector3::y()));
        let JointAngle::Imu(b) = w[1].angle else { panic!("{w:?}") };
        assert_eq!((b.imu, b.reference), (ImuId::Named(0), Some(ImuId::Named(1))));
        let err = |from: &str, to: &str| wiring_error(&text.replacen(from, to, 1), &names);
        assert_eq!(err("relative_to = \"imus.upper\"", "relative_to = \"imus.fore\"").0, "joints.b.angle.relative_to");
        let (key, why) = err("imu = \"imus.fore\"", "imu = \"imus.elbow\"");
        assert_eq!(key, "joints.b.angle.imu");
        assert!(why.contains("[\"imu\", \"imus.fore\", \"imus.upper\"]"), "{why}");
        let twice = "imu = \"imus.upper\", axis = [0.0, 0.0, 1.0] }";
        assert_eq!(
            err("imu = \"imus.fore\", axis = [0.0, 0.0, 1.0], relative_to = \"imus.upper\" }", twice).0,
            "joints.b.angle.imu"
        );
        assert_eq!(err("axis = [0.0, 0.0, 1.0]", "axis = [0.0, 0.0, 0.0]").0, "joints.b.angle.axis");
        // The pacing IMU gives c its roll: it cannot also be a's link IMU, but may be a reference.
        assert_eq!(err("imu = \"imus.upper\"", "imu = \"imu\"").0, "joints.a.angle.imu");
        let on_imu = text.replacen("relative_to = \"imus.upper\"", "relative_to = \"imu\"", 1);
        let w = parse(&on_imu).wiring(&robot(&names)).unwrap();
        assert!(matches!(w[1].angle, JointAngle::Imu(l) if l.reference == Some(ImuId::Pacing)));
        let unused = format!("{text}imus.spare = {{ port = \"/dev/s\" }}\n");
        assert_eq!(wiring_error(&unused, &names).0, "imus.spare");
        let looped =
            text.replacen("axis = [0.0, 2.0, 0.0] }", "axis = [0.0, 2.0, 0.0], relative_to = \"imus.fore\" }", 1);
        assert_eq!(wiring_error(&looped, &names).0, "joints.a.angle.relative_to");
    }

    #[test]
    fn analog_sensors_need_a_line_board_a_channel_of_their_own_and_two_points() {
        let text = "board = { protocol = \"line\", port = \"/dev/b\", pumps = [0, 1], valves = [{ pin = 0 }, { pin = 1 }] }\n\
             joints.a.angle = { kind = \"analog\", channel = 0, raw = [100, 900], rad = [0.0, 1.6] }\n\
             joints.b.angle = { kind = \"analog\", channel = 1, raw = [900, 100], rad = [0.0, 1.6] }\n";
        let w = parse(text).wiring(&robot(&["a", "b"])).unwrap();
        let JointAngle::Analog(b) = w[1].angle else { panic!("{w:?}") };
        assert_eq!((b.board, b.channel), (0, 1));
        // The two points, and the line through them both ways.
        assert_eq!(b.angle(900), Ok(0.0));
        assert_eq!(b.angle(100), Ok(1.6));
        assert_eq!(b.angle(500), Ok(0.8));
        assert_eq!(b.reading(0.8), 500);
        assert!(b.angle(0).unwrap_err().contains("reads 0, a rail"));
        assert!(b.angle(1023).is_err());
        let same = text.replace("channel = 1", "channel = 0");
        assert_eq!(wiring_error(&same, &["a", "b"]).0, "joints.b.angle.channel");
        let flat = text.replace("raw = [900, 100]", "raw = [900, 900]");
        assert_eq!(wiring_error(&flat, &["a", "b"]).0, "joints.b.angle.raw");
        let rail = text.replace("raw = [900, 100]", "raw = [1023, 100]");
        assert_eq!(wiring_error(&rail, &["a", "b"]).0, "joints.b.angle.raw");
        let firmata = text.replace("protocol = \"line\", ", "");
        assert_eq!(wiring_error(&firmata, &["a", "b"]).0, "joints.a.angle.board");
        let elsewhere = text.replace("channel = 1,", "board = \"second_board\", channel = 1,");
        assert_eq!(wiring_error(&elsewhere, &["a", "b"]).0, "joints.b.angle.board");
    }

    #[test]
    fn each_joint_has_a_pump_and_a_valve_of_its_own_on_any_board() {
        let text = format!(
            "{PORTS}board.pumps = [9]\nboard.valves = [{{ pin = 7 }}]\n\
             second_board = {{ port = \"/dev/c\", pumps = [5], valves = [{{ pin = 4 }}] }}\n\
             joints.abad.pump = 1\njoints.fe.pump = 0\n"
        );
        let w = parse(&text).wiring(&robot(&["abad", "fe"])).unwrap();
        assert_eq!(w.iter().map(|w| (w.pump, w.valve)).collect::<Vec<_>>(), [(1, 1), (0, 0)]);
        let twice = text.replace("joints.fe.pump = 0", "joints.fe.pump = 1");
        assert_eq!(
            wiring_error(&twice, &["abad", "fe"]),
            (
                "joints.fe.pump".into(),
                "is pump 1 (second_board pin 5), which already drives joint abad: each joint needs a pump of its own"
                    .into()
            )
        );
        let beyond = text.replace("joints.fe.pump = 0", "joints.fe.pump = 2");
        assert_eq!(wiring_error(&beyond, &["abad", "fe"]).0, "joints.fe.pump");
        let valve = format!("{text}joints.fe.valve = 1\n");
        assert_eq!(wiring_error(&valve, &["abad", "fe"]).0, "joints.fe.valve");
        let stranger = format!("{text}joints.elbow.pump = 0\n");
        assert_eq!(wiring_error(&stranger, &["abad", "fe"]).0, "joints.elbow");
    }
}
