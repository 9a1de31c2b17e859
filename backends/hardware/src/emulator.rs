//! The emulator: the plant model behind the same bytes a rig sends and hears. Each IMU
//! period it takes the board bytes that arrived, lets the board state machine of `board`
//! act on them, drives the plant with the resulting pump duties, and writes the upper-arm
//! IMU's frames for the new joint angles, with any injected fault. Links are any
//! `Read`/`Write`: pseudo-terminals for the real thing, buffers in tests.

use std::io::{ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::{Rotation3, Unit, UnitQuaternion, Vector3};
use softtrack_api::{Backend, Command, Sample};
use softtrack_plant::Plant;

use crate::backend::{ImuId, JointAngle, Wiring};
use crate::board::{FirmataBoardState, Firmware, LineBoardState, Outputs};
use crate::kinematics::direction;
use crate::witmotion::Frame;

/// How the emulated IMU sits: the rotation from its world frame to the shoulder frame
/// (which must send world up, z, to shoulder up, −x) and the sensor axis along the arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rig {
    pub world_to_shoulder: Rotation3<f64>,
    pub arm_axis: Unit<Vector3<f64>>,
}

impl Rig {
    /// A rig facing `heading_rad` about the vertical, sensor x along the arm.
    pub fn facing(heading_rad: f64) -> Rig {
        let upright = Rotation3::rotation_between(&Vector3::z(), &-Vector3::x()).expect("not antiparallel");
        Rig {
            world_to_shoulder: upright * Rotation3::from_axis_angle(&Vector3::z_axis(), heading_rad),
            arm_axis: Vector3::x_axis(),
        }
    }

    /// The sensor orientation (sensor to world) with the arm at `theta`. The sensor's roll
    /// about the arm is whatever the shortest rotation gives; the angles do not depend on it.
    pub fn imu_orientation(&self, theta: [f64; 2]) -> UnitQuaternion<f64> {
        let arm_world = self.world_to_shoulder.inverse() * direction(theta);
        UnitQuaternion::rotation_between(&self.arm_axis.into_inner(), &arm_world)
            .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI))
    }

    /// The frames the IMU sends each period: quaternion (0x59) and Euler angles (0x53).
    pub fn frames(&self, theta: [f64; 2]) -> [Frame; 2] {
        let q = self.imu_orientation(theta);
        let (roll, pitch, yaw) = q.euler_angles();
        [
            Frame::Quaternion { wxyz: [q.w, q.i, q.j, q.k] },
            Frame::Angle { deg: [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()], extra: 0 },
        ]
    }
}

/// A WitMotion sensor's settings, as its registers hold them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorSettings {
    pub baud: u32,
    pub rate_hz: f64,
    /// The output content register (RSW): bit k sends frame type 0x50 + k.
    pub content: u16,
}

impl SensorSettings {
    /// A WT901 as it comes out of the box: 9600 baud, 10 Hz, acceleration, angular
    /// velocity, angle and magnetic field (RSW 0x1E), and no quaternion.
    pub fn factory() -> SensorSettings {
        SensorSettings { baud: 9600, rate_hz: 10.0, content: 0x1E }
    }

    /// A sensor already set up for softtrack: quaternion and angle at `rate_hz`.
    pub fn ready(baud: u32, rate_hz: f64) -> SensorSettings {
        SensorSettings { baud, rate_hz, content: (1 << 3) | (1 << 9) }
    }

    fn sends(&self, kind: u8) -> bool {
        crate::witmotion::content_bit(kind).is_some_and(|bit| self.content & bit != 0)
    }
}

/// The sensor as the emulator plays it, per the WitMotion manual: register writes
/// (`FF AA reg lo hi`) take effect only within 10 s of the unlock command; RSW, RRATE and BAUD
/// change what it sends, how often and how fast; a read (`FF AA 27 reg 00`) is answered with
/// a 0x5F frame of four registers. A serial line carries a tenth of its baud in bytes per
/// second: frames that do not fit are not sent. A host listening at another baud than the
/// sensor's hears noise, and the sensor hears the host's commands as noise too.
#[derive(Clone, Debug)]
pub struct Sensor {
    pub settings: SensorSettings,
    /// The baud the host's port is set to, when the link can tell.
    pub host_baud: Option<u32>,
    unlocked_until: Option<Duration>,
    commands: Vec<u8>,
    /// Frame sets owed, in fractions of one.
    owed: f64,
    /// Bytes the line can still carry this period.
    budget: f64,
    noise: u64,
}

impl Sensor {
    pub fn new(settings: SensorSettings) -> Sensor {
        Sensor {
            settings,
            host_baud: None,
            unlocked_until: None,
            commands: Vec::new(),
            owed: 1.0,
            budget: 0.0,
            noise: 0x9E37_79B9_7F4A_7C15,
        }
    }

    fn in_tune(&self) -> bool {
        self.host_baud.is_none_or(|b| b == self.settings.baud)
    }

    /// Register value, as the sensor would report it.
    fn register(&self, reg: u8) -> u16 {
        use crate::witmotion::{baud_code, rate_code, register};
        match reg {
            register::CONTENT => self.settings.content,
            register::RATE => rate_code(self.settings.rate_hz).unwrap_or(0),
            register::BAUD => baud_code(self.settings.baud).unwrap_or(0),
            _ => 0,
        }
    }

    /// Bytes from the host at emulator time `now`; returns the replies to register reads.
    pub fn hear(&mut self, bytes: &[u8], now: Duration) -> Vec<u8> {
        use crate::witmotion::{REGISTER_REPLY, baud_of_code, rate_of_code, register};
        let mut replies = Vec::new();
        if !self.in_tune() {
            return replies;
        }
        self.commands.extend_from_slice(bytes);
        while let Some(start) = self.commands.windows(2).position(|w| w == [0xFF, 0xAA]) {
            if self.commands.len() < start + 5 {
                self.commands.drain(..start);
                break;
            }
            let c: Vec<u8> = self.commands.drain(..start + 5).skip(start).collect();
            let (reg, value) = (c[2], u16::from_le_bytes([c[3], c[4]]));
            let unlocked = self.unlocked_until.is_some_and(|u| now < u);
            match reg {
                register::UNLOCK if value == 0xB588 => self.unlocked_until = Some(now + Duration::from_secs(10)),
                register::READ => {
                    let mut d = [0u8; 8];
                    for i in 0..4 {
                        d[2 * i..2 * i + 2].copy_from_slice(&self.register(value as u8 + i as u8).to_le_bytes());
                    }
                    replies.extend(Frame::Other { kind: REGISTER_REPLY, data: d }.encode());
                }
                register::CONTENT if unlocked => self.settings.content = value,
                register::RATE if unlocked => {
                    if let Some(hz) = rate_of_code(value) {
                        self.settings.rate_hz = hz;
                    }
                }
                register::BAUD if unlocked => {
                    if let Some(baud) = baud_of_code(value) {
                        self.settings.baud = baud;
                    }
                }
                _ => {}
            }
        }
        if self.commands.len() > 64 {
            self.commands.clear();
        }
        replies
    }

    /// How many frame sets are due in a period of `period`.
    fn due(&mut self, period: Duration) -> u32 {
        self.budget = (self.budget + f64::from(self.settings.baud) / 10.0 * period.as_secs_f64()).min(4096.0);
        let n = self.owed.floor();
        self.owed += self.settings.rate_hz * period.as_secs_f64() - n;
        n as u32
    }

    /// Put one frame's bytes on the line, if it has room for them; as noise if the host
    /// listens at another baud.
    fn put(&mut self, frame: &[u8], out: &mut Vec<u8>) {
        if self.budget < frame.len() as f64 {
            return;
        }
        self.budget -= frame.len() as f64;
        if self.in_tune() {
            out.extend_from_slice(frame);
        } else {
            for _ in frame {
                // xorshift: what a UART at the wrong baud makes of the bits.
                self.noise ^= self.noise << 13;
                self.noise ^= self.noise >> 7;
                self.noise ^= self.noise << 17;
                out.push(self.noise as u8);
            }
        }
    }
}

impl Rig {
    /// Every frame type the emulated sensor can send, in type order, for the arm at `theta`
    /// at emulator time `t`: time, acceleration (gravity, in the sensor's axes), angular
    /// velocity (zero: the rates are not modelled), angle, magnetic field (a fixed field
    /// pointing north and down), quaternion.
    pub fn sensor_frames(&self, theta: [f64; 2], t: Duration) -> [Frame; 6] {
        sensor_frames(&self.imu_orientation(theta), t)
    }
}

/// Every frame type an emulated sensor of orientation `q` (sensor to world) can send at
/// emulator time `t`, in type order: see [`Rig::sensor_frames`].
pub fn sensor_frames(q: &UnitQuaternion<f64>, t: Duration) -> [Frame; 6] {
    let (roll, pitch, yaw) = q.euler_angles();
    let g = q.inverse() * Vector3::z();
    let field = q.inverse() * Vector3::new(0.0, 0.2, -0.4);
    let ms = t.as_millis();
    let mut mag = [0u8; 8];
    for (i, c) in field.iter().enumerate() {
        mag[2 * i..2 * i + 2].copy_from_slice(&((c * 10000.0) as i16).to_le_bytes());
    }
    [
        Frame::Time {
            year: 26,
            month: 12,
            day: 16,
            hour: (ms / 3_600_000 % 24) as u8,
            minute: (ms / 60_000 % 60) as u8,
            second: (ms / 1000 % 60) as u8,
            millisecond: (ms % 1000) as u16,
        },
        Frame::Acceleration { g: [g.x, g.y, g.z], temperature_c: 25.0 },
        Frame::AngularVelocity { deg_per_s: [0.0; 3], extra: 0 },
        Frame::Angle { deg: [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()], extra: 0 },
        Frame::Other { kind: 0x54, data: mag },
        Frame::Quaternion { wxyz: [q.w, q.i, q.j, q.k] },
    ]
}

/// The plant's true angles at each tick, by the instant the tick's frames left (what the
/// emulated Motive films, at its own instants), with the angles its sensors measured then.
#[derive(Debug, Default)]
pub struct TruthTrack {
    ticks: std::collections::VecDeque<(Instant, Vec<f64>)>,
    /// Every tick since the last take: (instant, true angles, measured angles, board live).
    pub taken: Vec<(Instant, Vec<f64>, Vec<f64>, bool)>,
    /// Whether to keep `taken` (someone logs it).
    pub keep: bool,
}

impl TruthTrack {
    /// Seconds of ticks kept: more than any latency the emulated Motive is given.
    const KEPT: Duration = Duration::from_secs(2);

    fn push(&mut self, at: Instant, truth: &[f64], measured: &[f64], live: bool) {
        self.ticks.push_back((at, truth.to_vec()));
        while self.ticks.front().is_some_and(|(t, _)| at.duration_since(*t) > Self::KEPT) {
            self.ticks.pop_front();
        }
        if self.keep {
            self.taken.push((at, truth.to_vec(), measured.to_vec(), live));
        }
    }

    /// The true angles at `at`: interpolated between the ticks around it, extrapolated from
    /// the last two past the newest; none before the first two ticks.
    pub fn at(&self, at: Instant) -> Option<Vec<f64>> {
        let n = self.ticks.len();
        if n < 2 {
            return None;
        }
        let b = self.ticks.partition_point(|(t, _)| *t < at).clamp(1, n - 1);
        let ((ta, a), (tb, b)) = (&self.ticks[b - 1], &self.ticks[b]);
        let span = tb.duration_since(*ta).as_secs_f64();
        let since = at.saturating_duration_since(*ta).as_secs_f64() - ta.saturating_duration_since(at).as_secs_f64();
        let w = if span > 0.0 { since / span } else { 0.0 };
        Some(a.iter().zip(b).map(|(a, b)| a + (b - a) * w).collect())
    }
}

/// What the emulated Motive tracks: for the shoulder, a `torso` body (id 1) and an
/// `upper_arm` body (id 2) oriented as the IMU's rig has the arm; for any other robot, a
/// `base` body (id 1) and one body per joint, named after it (ids from 2), each turned about
/// Motive's x axis (horizontal) by its joint's angle. Poses are in Motive's frame: y up, metres.
#[derive(Clone, Debug)]
pub struct MocapScene {
    pub rig: Rig,
    /// The robot's joints, in the file's order.
    pub joints: Vec<String>,
}

/// The turn from a z-up world (the IMUs') to Motive's y-up one: −90° about x.
fn motive_from_z_up() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2)
}

impl MocapScene {
    fn shoulder(&self) -> bool {
        self.joints.iter().map(String::as_str).eq(softtrack_api::SHOULDER)
    }

    /// The bodies, as Motive names them, with their ids.
    pub fn bodies(&self) -> Vec<crate::natnet::Body> {
        let body = |name: &str, id: i32| crate::natnet::Body { name: name.into(), id };
        if self.shoulder() {
            return vec![body("torso", 1), body("upper_arm", 2)];
        }
        let mut bodies = vec![body("base", 1)];
        bodies.extend(self.joints.iter().zip(2..).map(|(j, id)| body(j, id)));
        bodies
    }

    /// Each body's pose with the joints at `theta` (true angles), every body tracked.
    pub fn poses(&self, theta: &[f64]) -> Vec<natnet::RigidBody> {
        let to_motive = motive_from_z_up();
        let pose = |id: i32, at: Vector3<f64>, q: UnitQuaternion<f64>| natnet::RigidBody {
            id,
            position: [at.x as f32, at.y as f32, at.z as f32],
            orientation: [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
            mean_marker_error: 0.0,
            params: 1,
        };
        // The torso's marker cluster stands 1 m up, the shoulder 0.1 m beside it.
        let torso = Vector3::new(0.0, 1.0, 0.0);
        if self.shoulder() && theta.len() == 2 {
            let arm = self.rig.imu_orientation([theta[0], theta[1]]);
            let along = to_motive * (arm * self.rig.arm_axis.into_inner());
            // The upper arm's cluster sits halfway down its 0.14 m.
            let at = torso + Vector3::new(0.1, 0.0, 0.0) + along * 0.07;
            return vec![pose(1, torso, UnitQuaternion::identity()), pose(2, at, to_motive * arm)];
        }
        let mut poses = vec![pose(1, torso, UnitQuaternion::identity())];
        poses.extend(theta.iter().zip(2..).map(|(&th, id)| {
            let at = torso + Vector3::new(0.05 * f64::from(id - 1), 0.0, 0.0);
            pose(id, at, UnitQuaternion::from_axis_angle(&Vector3::x_axis(), th))
        }));
        poses
    }
}

/// Faults the emulator injects, each a switch. The timed ones start at a time in seconds
/// counted from when the board first leaves the safe state (the first trial starting, however
/// long the host took to open the ports), and last until the emulator stops.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Faults {
    /// Drop every n-th frame.
    pub drop_every: Option<u32>,
    /// Flip a data bit in every n-th frame (its sum then fails).
    pub corrupt_every: Option<u32>,
    /// Send nothing from this time on, the port staying open.
    pub stall_after_s: Option<f64>,
    /// Keep sending, but the same values from this time on: a frozen sensor.
    pub freeze_after_s: Option<f64>,
    /// Close the IMU's port at this time: an unplugged sensor.
    pub disconnect_after_s: Option<f64>,
    /// Send quaternions of norm 0.5 from this time on: firmware sending garbage with
    /// valid sums.
    pub implausible_after_s: Option<f64>,
    /// Add [`SLIP_RAD`] to the AB/AD angle the IMU sees from this time on: the sensor's strap
    /// slipping round the arm; on a rig of analog sensors, to the first one's angle: a bend
    /// sensor shifting in its sleeve.
    pub slip_after_s: Option<f64>,
    /// Close the board's port at this time: an unplugged board. The emulated firmware keeps
    /// running, so a line-protocol board's own watchdog is what vents it then.
    pub board_disconnect_after_s: Option<f64>,
    /// A line-protocol board sends nothing more from this time on, but still acts on what it
    /// hears: its replies' path broke.
    pub board_mute_after_s: Option<f64>,
    /// The first joint's analog sensor reads 0 from this time on: its wiper wire broke (the
    /// input is pulled to ground).
    pub sensor_lost_after_s: Option<f64>,
}

/// How fast a vented actuator lets the arm drop back to rest: the infant-sized arm is light
/// and the fabric bellows empty through an open valve in well under a second.
pub const DEFLATE_TIME_CONSTANT_S: f64 = 0.3;

/// How far a slipped IMU strap turns the sensor, in rad: from anywhere in the AB/AD range
/// (0.17 to 1.40 rad) to past its top plus any margin.
pub const SLIP_RAD: f64 = 1.5;

/// What the emulator does with frame number `n` at time `t`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fate {
    Send,
    Drop,
    Corrupt,
    Stall,
    Disconnect,
}

impl Faults {
    pub fn fate(&self, n: u64, t_s: f64) -> Fate {
        let every = |k: Option<u32>| k.is_some_and(|k| k > 0 && (n + 1) % u64::from(k) == 0);
        if self.disconnect_after_s.is_some_and(|d| t_s >= d) {
            Fate::Disconnect
        } else if self.stall_after_s.is_some_and(|s| t_s >= s) {
            Fate::Stall
        } else if every(self.drop_every) {
            Fate::Drop
        } else if every(self.corrupt_every) {
            Fate::Corrupt
        } else {
            Fate::Send
        }
    }

    /// Whether the values are frozen at time `t`.
    pub fn frozen(&self, t_s: f64) -> bool {
        self.freeze_after_s.is_some_and(|f| t_s >= f)
    }

    /// The timed faults by name, with their start times, in the order they start.
    pub fn timed(&self) -> Vec<(&'static str, f64)> {
        let mut out: Vec<(&'static str, f64)> = [
            ("stall", self.stall_after_s),
            ("freeze", self.freeze_after_s),
            ("disconnect", self.disconnect_after_s),
            ("implausible", self.implausible_after_s),
            ("slip", self.slip_after_s),
            ("board-disconnect", self.board_disconnect_after_s),
            ("board-mute", self.board_mute_after_s),
            ("sensor-lost", self.sensor_lost_after_s),
        ]
        .into_iter()
        .filter_map(|(name, t)| Some((name, t?)))
        .collect();
        out.sort_by(|a, b| a.1.total_cmp(&b.1));
        out
    }
}

/// What the emulator reports as it runs: the board's outputs every period, and each timed
/// fault when it starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Report<'a> {
    Outputs(&'a Outputs),
    Fault(&'static str),
    /// Board number `.0` (in the order of `boards`): its port was opened by the host
    /// (`"port opened"`), or its firmware started after a reset (`"firmware started"`).
    Board(usize, &'static str),
}

/// The bytes of `frame` with one data bit flipped, so that its sum fails.
pub fn corrupted(frame: &Frame) -> [u8; 11] {
    let mut b = frame.encode();
    b[4] ^= 0x01;
    b
}

/// The board firmware the emulator plays.
#[derive(Clone, Debug)]
pub enum BoardSide {
    Firmata(FirmataBoardState),
    Line(LineBoardState),
    /// A board outside the emulator: see [`ExternalBoard`].
    External(ExternalBoard),
}

impl BoardSide {
    fn firmware(&mut self) -> &mut dyn Firmware {
        match self {
            BoardSide::Firmata(b) => b,
            BoardSide::Line(b) => b,
            BoardSide::External(b) => b,
        }
    }

    fn outputs(&self) -> Outputs {
        match self {
            BoardSide::Firmata(b) => b.outputs(),
            BoardSide::Line(b) => b.outputs().clone(),
            BoardSide::External(b) => b.outputs(),
        }
    }
}

/// A board the emulator does not play, such as real firmware running in an AVR simulator:
/// the host talks to it on its own port, and the plant follows its outputs, which whoever
/// watches its pins sets here. Its port in the emulator is never opened.
#[derive(Clone, Debug)]
pub struct ExternalBoard {
    pub outputs: std::sync::Arc<std::sync::Mutex<Outputs>>,
}

impl ExternalBoard {
    /// Safe until told otherwise: a board that has said nothing drives nothing.
    pub fn new(pumps: usize, valves: usize) -> ExternalBoard {
        ExternalBoard { outputs: std::sync::Arc::new(std::sync::Mutex::new(Outputs::safe(pumps, valves))) }
    }
}

impl Firmware for ExternalBoard {
    fn hear(&mut self, _: &[u8], _: Duration) -> Vec<u8> {
        Vec::new()
    }
    fn port_opened(&mut self, _: Duration) {}
    fn outputs(&self) -> Outputs {
        self.outputs.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone()
    }
    fn booting(&self) -> bool {
        false
    }
}

/// The emulated rig.
pub struct Emulator {
    pub plant: Plant,
    pub rig: Rig,
    /// One or two boards; their pumps and valves are numbered across them in order.
    pub boards: Vec<BoardSide>,
    /// Each joint's pump, valve and angle sensor, as the host's config has them: the arm is
    /// plumbed and wired as the host expects. An IMU is played when the angles are the
    /// shoulder's kinematics; each analog sensor is played on its line board's channel.
    pub wiring: Vec<Wiring>,
    pub period: Duration,
    pub faults: Faults,
    frame_no: u64,
    frozen: Option<[f64; 2]>,
    /// Emulator time at which the board first left the safe state: zero of the fault clock.
    live_since: Option<Duration>,
    /// A person moves the arm while the board is safe: see [`Stroke`].
    pub hand: Option<Stroke>,
    /// When the hand's strokes started: see [`Stroke`].
    hand_since: Option<Duration>,
    /// A second IMU on the arm, turned [`SECOND_IMU_ROLL_RAD`] about it; the fault switches
    /// act on the first IMU only, so the second one sees what really happens.
    pub second_imu: bool,
    /// The first IMU: its settings, registers and serial line.
    pub sensor: Sensor,
    /// The IMUs of `imus`, in the order of their names, each on the link whose joint it
    /// measures (see [`Emulator::orientation`]). When no IMU paces, the fault switches act on
    /// the first of them.
    pub named: Vec<Sensor>,
    /// The orientation the faulted IMU froze at, when it is not the shoulder's.
    frozen_at: Option<UnitQuaternion<f64>>,
    /// The plant's true angles after the last period, for whoever watches the arm from
    /// outside (the emulated motion capture).
    pub truth: std::sync::Arc<std::sync::Mutex<TruthTrack>>,
}

/// How far the heading of every emulated IMU's world wanders, in rad, over a period of
/// [`HEADING_PERIOD_S`]: a 6-axis sensor's yaw drifts freely, and joints measured against
/// gravity must not see it.
pub const HEADING_WANDER_RAD: f64 = 0.5;
pub const HEADING_PERIOD_S: f64 = 20.0;

/// How a reference IMU that no joint turns moves: a hand or a torso that turns about two
/// axes, by up to these angles (rad), slowly; joints measured against it must not see it.
pub const BASE_SWAY_RAD: [f64; 2] = [0.3, 0.2];

/// A link to the host as the emulator holds it.
pub trait HostLink: Read + Write {
    /// The baud the host set its end of the line to, if the link can tell.
    fn host_baud(&self) -> Option<u32> {
        None
    }
}

impl HostLink for serialport::TTYPort {
    fn host_baud(&self) -> Option<u32> {
        // A pseudo-terminal's settings are the host's, read from either end.
        serialport::SerialPort::baud_rate(self).ok()
    }
}

/// How the second IMU is turned about the arm against the first: the joint angles must not
/// depend on it.
pub const SECOND_IMU_ROLL_RAD: f64 = 0.7;

/// How a person's hand moves the limp arm: one out-and-back stroke after another, each
/// `period_s` long (the paper's demonstrations last 5 s), taking AB/AD up by `abad_rad` and
/// F/E by `fe_rad` and back, smooth at both ends (sin²), with 1 s at rest before and after.
/// The strokes start once the first board's firmware runs with the host's port open (after
/// an Uno's reset), so a host that calibrates within a second of bringing the board up
/// calibrates at rest.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stroke {
    pub abad_rad: f64,
    pub fe_rad: f64,
    pub period_s: f64,
}

impl Stroke {
    /// Where the hand has the arm at emulator time `t`, from the rest pose `rest`.
    pub fn angles(&self, t: Duration, rest: [f64; 2]) -> [f64; 2] {
        let phase = t.as_secs_f64() % (self.period_s + 2.0) - 1.0;
        let s = if (0.0..self.period_s).contains(&phase) {
            (std::f64::consts::PI * phase / self.period_s).sin().powi(2)
        } else {
            0.0
        };
        [rest[0] + self.abad_rad * s, rest[1] + self.fe_rad * s]
    }
}

impl Emulator {
    pub fn new(
        plant: Plant,
        rig: Rig,
        boards: Vec<BoardSide>,
        wiring: Vec<Wiring>,
        period: Duration,
        faults: Faults,
    ) -> Self {
        Emulator {
            plant,
            rig,
            boards,
            wiring,
            period,
            faults,
            frame_no: 0,
            frozen: None,
            live_since: None,
            hand: None,
            hand_since: None,
            second_imu: false,
            sensor: Sensor::new(SensorSettings::ready(115_200, 1.0 / period.as_secs_f64())),
            named: Vec::new(),
            frozen_at: None,
            truth: std::sync::Arc::new(std::sync::Mutex::new(TruthTrack::default())),
        }
    }

    /// Whether the rig's pacing IMU (`imu`) is played: when a joint's angle comes from it.
    pub fn plays_pacing_imu(&self) -> bool {
        self.wiring.iter().any(|w| match w.angle {
            JointAngle::Shoulder(_) | JointAngle::Axis(_) => true,
            JointAngle::Imu(l) => l.imu == ImuId::Pacing || l.reference == Some(ImuId::Pacing),
            JointAngle::Analog(_) => false,
        })
    }

    /// The orientation (sensor to world) of IMU `id` with the joints at `theta` at time `t_s`.
    /// An IMU that measures a joint sits on that joint's outer link: the inner link's pose
    /// (the world, its heading wandering, for a joint against gravity; the reference IMU's,
    /// and a fixed mount, for one against a reference), a mount that lays the joint's axis
    /// level, then the joint's turn about it. The pacing IMU otherwise gives the shoulder's
    /// kinematics or its Euler angles; a reference that no joint turns sways.
    pub fn orientation(&self, id: ImuId, theta: &[f64], t_s: f64) -> UnitQuaternion<f64> {
        use std::f64::consts::{PI, TAU};
        let heading = UnitQuaternion::from_axis_angle(
            &Vector3::z_axis(),
            HEADING_WANDER_RAD * (TAU * t_s / HEADING_PERIOD_S).sin(),
        );
        let measures = self.wiring.iter().zip(theta).find_map(|(w, &th)| match w.angle {
            JointAngle::Imu(l) if l.imu == id => Some((l, th)),
            _ => None,
        });
        if let Some((l, th)) = measures {
            let axis = l.link.axis;
            let level = UnitQuaternion::rotation_between(&axis, &Vector3::x())
                .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI));
            // The config refuses a loop of references, so this ends.
            let inner = match l.reference {
                None => heading,
                Some(r) => self.orientation(r, theta, t_s) * UnitQuaternion::from_euler_angles(0.4, -0.3, 0.8),
            };
            return inner * level * UnitQuaternion::from_axis_angle(&axis, th);
        }
        let shoulder = |i: usize| {
            self.wiring.iter().zip(theta).find(|(w, _)| w.angle == JointAngle::Shoulder(i)).map(|(_, &th)| th)
        };
        if id == ImuId::Pacing {
            if let (Some(abad), Some(fe)) = (shoulder(0), shoulder(1)) {
                return self.rig.imu_orientation([abad, fe]);
            }
            // Each Euler axis at its joint's angle (θ = sign · angle), the others at 0.
            let mut euler = None;
            for (w, &th) in self.wiring.iter().zip(theta) {
                if let JointAngle::Axis(m) = w.angle {
                    euler.get_or_insert([0.0; 3])[m.axis as usize] = m.sign * th;
                }
            }
            if let Some([roll, pitch, yaw]) = euler {
                return UnitQuaternion::from_euler_angles(roll, pitch, yaw);
            }
        }
        let sway = |k: usize, period_s: f64| BASE_SWAY_RAD[k] * (TAU * t_s / period_s).sin();
        heading
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), sway(0, 9.0))
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), sway(1, 13.0))
    }

    /// One IMU period at emulator time `t`: each board's bytes in, plant step, each IMU's
    /// frames out (`imu_tx` has one buffer per IMU, `board_rx` and `board_tx` one per board).
    /// Returns the boards' outputs after this period, numbered across the boards.
    pub fn tick(
        &mut self,
        t: Duration,
        board_rx: &[Vec<u8>],
        board_tx: &mut [Vec<u8>],
        imu_tx: &mut [Vec<u8>],
    ) -> Outputs {
        let mut outputs = Outputs { pwm_percent: Vec::new(), vented: Vec::new() };
        if self.faults.board_mute_after_s.is_some_and(|m| self.fault_clock(t) >= m) {
            for board in &mut self.boards {
                if let BoardSide::Line(b) = board {
                    b.mute_from.get_or_insert(t);
                }
            }
        }
        for ((board, rx), tx) in self.boards.iter_mut().zip(board_rx).zip(board_tx) {
            tx.extend(board.firmware().hear(rx, t));
            let mine = board.outputs();
            outputs.pwm_percent.extend(mine.pwm_percent);
            outputs.vented.extend(mine.vented);
        }
        if self.live_since.is_none() && !outputs.is_safe() {
            self.live_since = Some(t);
        }
        // A vented valve lets the air out: its pump's drive does not reach the actuator.
        let drive = |pump: usize| match (outputs.pwm_percent.get(pump), outputs.vented.get(pump)) {
            (Some(&u), Some(false)) | (Some(&u), None) => u,
            _ => 0.0,
        };
        let command = Command { pwm_percent: self.wiring.iter().map(|w| drive(w.pump)).collect() };
        // The plant cannot fail on a finite command.
        let _ = self.plant.write(&command);
        for (joint, w) in self.wiring.iter().enumerate() {
            if outputs.vented.get(w.valve) == Some(&true) {
                self.plant.deflate(joint, self.period.as_secs_f64(), DEFLATE_TIME_CONSTANT_S);
            }
        }
        let ts = self.fault_clock(t);
        // What the sensors measure: the plant's angles with its sensor noise, so that a rig
        // at rest flickers in the last bits as a real one does.
        let n = self.wiring.len();
        let truth = self.plant.true_angles().to_vec();
        let mut sample = Sample::new(n);
        let measured: Vec<f64> = match self.plant.read(&mut sample) {
            Ok(()) => sample.joints.iter().map(|j| j.angle).collect(),
            Err(_) => truth.clone(),
        };
        // This tick's frames leave now: the instant whose truth they carry.
        self.truth.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push(
            Instant::now(),
            &truth,
            &measured,
            !outputs.is_safe(),
        );
        // Each analog sensor on its board's channel. The first one's wire breaks with its
        // fault, and it slips in its sleeve with the slip fault, reading SLIP_RAD more.
        let lost = self.faults.sensor_lost_after_s.is_some_and(|at| ts >= at);
        let slipped = self.faults.slip_after_s.is_some_and(|at| ts >= at);
        let mut first = true;
        for (w, &angle) in self.wiring.iter().zip(&measured) {
            if let JointAngle::Analog(a) = w.angle
                && let Some(BoardSide::Line(board)) = self.boards.get_mut(a.board)
                && let Some(raw) = board.adc.get_mut(a.channel)
            {
                *raw = match (first, lost, slipped) {
                    (true, true, _) => 0,
                    (true, false, true) => a.reading(angle + SLIP_RAD),
                    _ => a.reading(angle),
                };
                first = false;
            }
        }
        let after = |at: Option<f64>| at.is_some_and(|at| ts >= at);
        let pacing = self.plays_pacing_imu();
        let second = usize::from(self.second_imu && pacing);
        let t_s = t.as_secs_f64();
        // The IMUs of `imus`, after the pacing and the second one; the faults act on the
        // first of them when no IMU paces.
        for i in 0..self.named.len() {
            let mut q = self.orientation(ImuId::Named(i), &measured, t_s);
            let faulted = i == 0 && !pacing;
            if faulted {
                q = self.faulted(ImuId::Named(i), q, ts);
            }
            let tx = &mut imu_tx[usize::from(pacing) + second + i];
            let frames = sensor_frames(&q, t);
            let faults = faulted.then_some((&self.faults, ts));
            put_frames(&mut self.named[i], &frames, faults, &mut self.frame_no, self.period, tx);
        }
        if !pacing {
            return outputs;
        }
        let shoulder = self.wiring.iter().any(|w| matches!(w.angle, JointAngle::Shoulder(_)));
        let frames = if shoulder {
            let truth = [truth[0], truth[1]];
            let measured = [measured[0], measured[1]];
            let measured = if let Some(stroke) = self.hand.filter(|_| outputs.is_safe()) {
                // The hand moves the arm; the IMU adds its own noise as ever.
                let since = t.saturating_sub(self.hand_since.unwrap_or(t));
                let hand = stroke.angles(since, [self.plant.rest_angle(0), self.plant.rest_angle(1)]);
                [0, 1].map(|i| hand[i] + measured[i] - truth[i])
            } else {
                measured
            };
            if let Some(tx) = imu_tx.get_mut(1).filter(|_| self.second_imu) {
                let q = self.rig.imu_orientation(measured)
                    * UnitQuaternion::from_axis_angle(&self.rig.arm_axis, SECOND_IMU_ROLL_RAD);
                tx.extend_from_slice(&Frame::Quaternion { wxyz: [q.w, q.i, q.j, q.k] }.encode());
            }
            let mut theta = if self.faults.frozen(ts) { *self.frozen.get_or_insert(measured) } else { measured };
            if after(self.faults.slip_after_s) {
                theta[0] += SLIP_RAD;
            }
            self.rig.sensor_frames(theta, t)
        } else {
            let q = self.orientation(ImuId::Pacing, &measured, t_s);
            sensor_frames(&self.faulted(ImuId::Pacing, q, ts), t)
        };
        put_frames(
            &mut self.sensor,
            &frames,
            Some((&self.faults, ts)),
            &mut self.frame_no,
            self.period,
            &mut imu_tx[0],
        );
        outputs
    }

    /// The sensor behind IMU link `k` (the pacing IMU's, the second one's, then those of
    /// `imus`); the second IMU is played as a bare stream of quaternions.
    fn sensor_on_link(&mut self, k: usize) -> Option<&mut Sensor> {
        let pacing = usize::from(self.plays_pacing_imu());
        let second = usize::from(self.second_imu) * pacing;
        match k {
            0 if pacing == 1 => Some(&mut self.sensor),
            _ if k < pacing + second => None,
            _ => self.named.get_mut(k - pacing - second),
        }
    }

    /// The faulted IMU `id`'s orientation `q` as it reports it at fault-clock time `ts`:
    /// frozen, or turned on its strap by [`SLIP_RAD`] about the axis of the joint it measures
    /// (its x axis if it measures none), which adds that much to the joint's angle.
    fn faulted(&mut self, id: ImuId, q: UnitQuaternion<f64>, ts: f64) -> UnitQuaternion<f64> {
        let q = if self.faults.frozen(ts) { *self.frozen_at.get_or_insert(q) } else { q };
        if !self.faults.slip_after_s.is_some_and(|at| ts >= at) {
            return q;
        }
        let axis = self
            .wiring
            .iter()
            .find_map(|w| match w.angle {
                JointAngle::Imu(l) if l.imu == id => Some(l.link.axis),
                _ => None,
            })
            .unwrap_or_else(Vector3::x_axis);
        q * UnitQuaternion::from_axis_angle(&axis, SLIP_RAD)
    }

    /// Seconds on the fault clock at emulator time `t`; minus infinity, before which no timed
    /// fault starts, until the board first goes live.
    pub fn fault_clock(&self, t: Duration) -> f64 {
        self.live_since.map_or(f64::NEG_INFINITY, |z| t.saturating_sub(z).as_secs_f64())
    }

    /// Run in real time until `stop` is set, with one link per IMU (the first paces the
    /// host) and one per board. Each board link must return from `read` at once when nothing
    /// is waiting (a port with a zero timeout). A link is dropped, which closes it, when its
    /// disconnect fault starts (the first IMU's, or every board's); the plant and the board
    /// firmware run on. `report` sees the boards' outputs every period and each timed fault
    /// as it starts.
    pub fn serve<I: HostLink, B: Read + Write>(
        &mut self,
        imus: Vec<I>,
        boards: Vec<B>,
        stop: &AtomicBool,
        mut report: impl FnMut(Duration, Report<'_>),
    ) -> std::io::Result<()> {
        let start = Instant::now();
        let mut imus: Vec<Option<I>> = imus.into_iter().map(Some).collect();
        let mut boards: Vec<Option<B>> = boards.into_iter().map(Some).collect();
        let timed = self.faults.timed();
        let mut started = 0;
        let mut rx = vec![Vec::new(); boards.len()];
        let mut board_tx = vec![Vec::new(); boards.len()];
        let mut imu_tx = vec![Vec::new(); imus.len().max(1)];
        let mut buf = [0u8; 1024];
        // Whether the host has each board's port open, and whether each board's firmware runs.
        let mut opened = vec![false; boards.len()];
        let mut running: Vec<bool> = self.boards.iter_mut().map(|b| !b.firmware().booting()).collect();
        for k in 1u32.. {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            let t = start.elapsed();
            let ts = self.fault_clock(t);
            while let Some(&(name, _)) = timed.get(started).filter(|f| ts >= f.1) {
                report(t, Report::Fault(name));
                started += 1;
            }
            if self.faults.disconnect_after_s.is_some_and(|d| ts >= d)
                && let Some(first) = imus.first_mut()
            {
                *first = None;
            }
            if self.faults.board_disconnect_after_s.is_some_and(|d| ts >= d) {
                boards.iter_mut().for_each(|b| *b = None);
            }
            for (i, (board, rx)) in boards.iter_mut().zip(&mut rx).enumerate() {
                rx.clear();
                let mut open = board.is_some();
                while let Some(link) = board.as_mut() {
                    match link.read(&mut buf) {
                        Ok(0) => break,
                        Ok(n) => rx.extend_from_slice(&buf[..n]),
                        Err(e) if host_absent(&e) => {
                            open = false;
                            break;
                        }
                        Err(e) if quiet(&e) => break,
                        Err(e) => return Err(e),
                    }
                }
                // Opening the port is what resets an Uno (DTR).
                if open && !opened[i] {
                    self.boards[i].firmware().port_opened(t);
                    report(t, Report::Board(i, "port opened"));
                }
                opened[i] = open;
            }
            board_tx.iter_mut().chain(&mut imu_tx).for_each(Vec::clear);
            // Each IMU hears the host's configuration commands, at the host's baud.
            for (k, link) in imus.iter_mut().enumerate() {
                let (Some(link), Some(sensor)) = (link.as_mut(), self.sensor_on_link(k)) else { continue };
                sensor.host_baud = link.host_baud();
                let mut heard = Vec::new();
                loop {
                    match link.read(&mut buf) {
                        Ok(0) => break,
                        Ok(n) => heard.extend_from_slice(&buf[..n]),
                        Err(e) if quiet(&e) => break,
                        Err(e) => return Err(e),
                    }
                }
                let replies = sensor.hear(&heard, t);
                imu_tx[k].extend(replies);
            }
            let outputs = self.tick(t, &rx, &mut board_tx, &mut imu_tx);
            for (i, board) in self.boards.iter_mut().enumerate() {
                let now_running = !board.firmware().booting();
                if now_running && !running[i] {
                    report(t, Report::Board(i, "firmware started"));
                }
                if i == 0 && now_running && opened[0] {
                    self.hand_since.get_or_insert(t);
                }
                running[i] = now_running;
            }
            report(t, Report::Outputs(&outputs));
            for (link, tx) in boards.iter_mut().zip(&board_tx) {
                if let Some(link) = link.as_mut() {
                    send(link, tx)?;
                }
            }
            for (link, tx) in imus.iter_mut().zip(&imu_tx) {
                if let Some(link) = link.as_mut() {
                    send(link, tx)?;
                }
            }
            let next = self.period * k;
            if let Some(wait) = next.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        Ok(())
    }
}

/// An error that only means "nothing now": a timeout, or a pseudo-terminal whose other side
/// is not open yet or was closed.
fn quiet(e: &std::io::Error) -> bool {
    crate::nothing_yet(e) || host_absent(e)
}

/// A pseudo-terminal whose other side no process holds open: the host has not opened the
/// port, or closed it (a hang-up, or EIO).
fn host_absent(e: &std::io::Error) -> bool {
    e.kind() == ErrorKind::BrokenPipe || e.raw_os_error() == Some(5)
}

/// Write what a device sends this period. A device does not wait for a host that is not
/// reading: what does not fit is lost, as on a real serial line.
fn send(link: &mut impl Write, bytes: &[u8]) -> std::io::Result<()> {
    match link.write_all(bytes).and_then(|()| link.flush()) {
        Err(e) if quiet(&e) => Ok(()),
        other => other,
    }
}

/// A board's pseudo-terminal, master end, read and written without blocking. Unlike
/// serialport's read, which reports a hang-up before the data, it still returns what the
/// host wrote just before it closed the port (the last safe state, say), then EIO.
struct PtyMaster(serialport::TTYPort);

impl PtyMaster {
    fn new(port: serialport::TTYPort) -> std::io::Result<PtyMaster> {
        use std::os::fd::AsRawFd;
        let fd = port.as_raw_fd();
        // SAFETY: fcntl on a descriptor that `port` holds open.
        let flags = unsafe { libc::fcntl(fd, libc::F_GETFL) };
        if flags < 0 || unsafe { libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) } < 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(PtyMaster(port))
    }
}

impl Read for PtyMaster {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        use std::os::fd::AsRawFd;
        // SAFETY: the descriptor is open while self.0 is, and buf is valid for its length.
        let n = unsafe { libc::read(self.0.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
        if n < 0 { Err(std::io::Error::last_os_error()) } else { Ok(n as usize) }
    }
}

impl HostLink for PtyMaster {
    fn host_baud(&self) -> Option<u32> {
        self.0.host_baud()
    }
}

impl Write for PtyMaster {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        use std::os::fd::AsRawFd;
        // SAFETY: as for read.
        let n = unsafe { libc::write(self.0.as_raw_fd(), buf.as_ptr().cast(), buf.len()) };
        if n < 0 { Err(std::io::Error::last_os_error()) } else { Ok(n as usize) }
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Send the frames a sensor owes this period of `period` on `tx`, those its settings ask
/// for, with the `faults` (at fault-clock time `.1`) if they act on it.
fn put_frames(
    sensor: &mut Sensor,
    frames: &[Frame; 6],
    faults: Option<(&Faults, f64)>,
    frame_no: &mut u64,
    period: Duration,
    tx: &mut Vec<u8>,
) {
    let implausible = faults.is_some_and(|(f, ts)| f.implausible_after_s.is_some_and(|at| ts >= at));
    for _ in 0..sensor.due(period) {
        for &frame in frames {
            if !sensor.settings.sends(frame.kind()) {
                continue;
            }
            let mut frame = frame;
            if let Frame::Quaternion { wxyz } = &mut frame
                && implausible
            {
                *wxyz = wxyz.map(|c| 0.5 * c);
            }
            let Some((f, ts)) = faults else {
                sensor.put(&frame.encode(), tx);
                continue;
            };
            match f.fate(*frame_no, ts) {
                Fate::Send => sensor.put(&frame.encode(), tx),
                Fate::Corrupt => sensor.put(&corrupted(&frame), tx),
                Fate::Drop | Fate::Stall | Fate::Disconnect => {}
            }
            *frame_no += 1;
        }
    }
}

/// Open a pseudo-terminal per IMU (one, or two with `second_imu`) and per board, tell
/// `ready` their paths (what the host opens, as it would /dev/ttyUSB0) as
/// `(imus, boards)`, and serve until `stop` is set.
pub fn serve_on_ptys(
    emulator: &mut Emulator,
    stop: &AtomicBool,
    ready: impl FnOnce(&[String], &[String]),
    report: impl FnMut(Duration, Report<'_>),
) -> std::io::Result<()> {
    use serialport::{SerialPort, TTYPort};
    let pairs = |n: usize, timeout: Duration| -> std::io::Result<(Vec<TTYPort>, Vec<TTYPort>)> {
        let (mut masters, mut slaves) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let (mut master, slave) = TTYPort::pair().map_err(std::io::Error::other)?;
            master.set_timeout(timeout).map_err(std::io::Error::other)?;
            masters.push(master);
            slaves.push(slave);
        }
        Ok((masters, slaves))
    };
    // The pacing IMU only for a rig whose angles come from it, then each of `imus`.
    let pacing = usize::from(emulator.plays_pacing_imu());
    let count = pacing * (1 + usize::from(emulator.second_imu)) + emulator.named.len();
    let (imus, imu_slaves) = pairs(count, Duration::ZERO)?;
    let imus = imus.into_iter().map(PtyMaster::new).collect::<std::io::Result<Vec<_>>>()?;
    let (boards, board_slaves) = pairs(emulator.boards.len(), Duration::ZERO)?;
    let boards = boards.into_iter().map(PtyMaster::new).collect::<std::io::Result<Vec<_>>>()?;
    let names = |ports: &[TTYPort]| -> std::io::Result<Vec<String>> {
        ports.iter().map(|p| p.name().ok_or_else(|| std::io::Error::other("pseudo-terminal without a name"))).collect()
    };
    ready(&names(&imu_slaves)?, &names(&board_slaves)?);
    // The IMUs' slaves stay open here, so that their masters can always be written. The
    // boards' are closed: each master then hangs up until the host opens the port, which
    // is how the emulator sees the open that resets an Uno.
    let _keep = imu_slaves;
    drop(board_slaves);
    emulator.serve(imus, boards, stop, report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::OrientationMapping;
    use crate::witmotion::Parser;

    #[test]
    fn emulated_frames_decode_to_the_joint_angles_after_calibration() {
        let rig = Rig::facing(0.7);
        let map = OrientationMapping::default();
        let start = [0.2, 0.2];
        let quaternion = |theta| {
            let bytes: Vec<u8> = rig.frames(theta).iter().flat_map(Frame::encode).collect();
            let frames = Parser::new().frames(&bytes);
            let Frame::Quaternion { wxyz } = frames[0] else { panic!("{frames:?}") };
            UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]))
        };
        let cal = map.calibrate(&quaternion(start), start).unwrap();
        for theta in [[0.6981, 0.2], [1.3963, 0.5585], [0.3, 0.3491]] {
            let got = cal.angles(&quaternion(theta));
            // The int16 quaternion resolves about 1/32768 per component: a few 1e-4 rad.
            for i in 0..2 {
                assert!((got[i] - theta[i]).abs() < 3e-4, "{got:?} vs {theta:?}");
            }
        }
    }

    /// Link IMUs as the emulator plays them, read back as the host calibrates them: the
    /// thumb against the swaying palm, the index against gravity under a wandering heading,
    /// the middle against the index. Measured against gravity instead, the thumb would be
    /// off by the palm's sway, so the check can fail.
    #[test]
    fn emulated_link_imus_decode_to_the_joint_angles_whatever_the_palm_and_heading() {
        use crate::backend::ImuLink;
        use crate::kinematics::LinkAxis;
        let link = |imu, axis: [f64; 3], reference| {
            let axis = Unit::new_normalize(Vector3::from(axis));
            JointAngle::Imu(ImuLink { imu: ImuId::Named(imu), link: LinkAxis { axis }, reference })
        };
        let palm = Some(ImuId::Named(3));
        let wiring = [
            link(0, [0.0, 1.0, 0.0], palm),
            link(1, [0.0, 0.0, 1.0], None),
            link(2, [1.0, 1.0, 0.0], Some(ImuId::Named(1))),
        ]
        .map(|angle| Wiring { pump: 0, valve: 0, angle });
        let params = softtrack_plant::PlantParams::preset(softtrack_plant::Preset::Linear, &[]);
        let emulator = Emulator::new(
            Plant::new(params, &[], 0.01),
            Rig::facing(0.0),
            Vec::new(),
            wiring.to_vec(),
            Duration::from_millis(10),
            Faults::default(),
        );
        let start = [0.1, 0.2, 0.3];
        let q = |id, theta: &[f64], t| emulator.orientation(ImuId::Named(id), theta, t);
        let cal: Vec<_> = wiring
            .iter()
            .enumerate()
            .map(|(j, w)| {
                let JointAngle::Imu(l) = w.angle else { unreachable!() };
                match l.reference {
                    None => l.link.against_gravity(&q(j, &start, 0.0), start[j]).unwrap(),
                    Some(ImuId::Named(r)) => l.link.against(&q(r, &start, 0.0), &q(j, &start, 0.0), start[j]),
                    Some(ImuId::Pacing) => unreachable!(),
                }
            })
            .collect();
        let JointAngle::Imu(thumb) = wiring[0].angle else { unreachable!() };
        let thumb_on_gravity = thumb.link.against_gravity(&q(0, &start, 0.0), start[0]).unwrap();
        let mut worst_on_gravity: f64 = 0.0;
        for k in 0..200 {
            let t = f64::from(k) * 0.1;
            let theta = [0.1 + 0.5 * (t * 0.3).sin().abs(), 1.2 * (t * 0.2).sin(), -0.8 * (t * 0.4).sin()];
            let reference = [Some(q(3, &theta, t)), None, Some(q(1, &theta, t))];
            for j in 0..3 {
                let got = cal[j].angle(&q(j, &theta, t), reference[j].as_ref()).unwrap();
                assert!((got - theta[j]).abs() < 1e-9, "joint {j} at {t} s: {got} vs {}", theta[j]);
            }
            let wrong = thumb_on_gravity.angle(&q(0, &theta, t), None).unwrap_or(f64::NAN);
            worst_on_gravity = worst_on_gravity.max((wrong - theta[0]).abs());
        }
        assert!(worst_on_gravity > 0.1, "the palm's sway must show against gravity: {worst_on_gravity}");
    }

    #[test]
    fn faults_pick_their_frames() {
        let f = Faults { drop_every: Some(5), corrupt_every: Some(3), stall_after_s: Some(2.0), ..Faults::default() };
        let fates: Vec<Fate> = (0..6).map(|n| f.fate(n, 0.0)).collect();
        assert_eq!(fates, [Fate::Send, Fate::Send, Fate::Corrupt, Fate::Send, Fate::Drop, Fate::Corrupt]);
        assert_eq!(f.fate(0, 2.5), Fate::Stall);
        let d = Faults { disconnect_after_s: Some(1.0), stall_after_s: Some(0.5), ..Faults::default() };
        assert_eq!(d.fate(0, 1.0), Fate::Disconnect);
        assert!(!Faults::default().frozen(1e9));
    }

    #[test]
    fn corrupted_frames_are_refused_by_the_parser() {
        let frame = Rig::facing(0.0).frames([0.5, 0.3])[0];
        let mut p = Parser::new();
        assert!(p.frames(&corrupted(&frame)).is_empty());
        assert_eq!(p.bad_sums, 1);
    }
}
