//! `softtrack emulate`: the rig's bytes from the plant model, over pseudo-terminals, so an
//! experiment can run with `backend.kind = "hardware"` on a machine with no rig.

use std::io::Write;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use softtrack_api::Backend;
use softtrack_hardware::board::{FirmataBoardState, LineBoardState, Outputs};
use softtrack_hardware::config::{HardwareConfig, Protocol};
use softtrack_hardware::emulator::{
    BoardSide, Emulator, ExternalBoard, Faults, MocapScene, Report, Rig, Sensor, SensorSettings, Stroke, TruthTrack,
    serve_on_ptys,
};
use softtrack_hardware::natnet::Server;
use softtrack_plant::{Plant, PlantParams, Preset};

use crate::experiment::config::{BackendPlan, Case};

/// Emulate the rig of `case`: its joint models, its plant parameters (the mannequin preset
/// when the case runs on hardware), its board protocol and pins (Firmata on the default pins
/// when it names none), at its loop rate. Prints `imu PATH` and `board PATH`, then serves
/// until killed, printing a line at each change of the board between the safe state and any
/// other (`1.234 board safe`, `1.234 board live`), when the host opens a board's port and
/// when its firmware starts after the reset that causes (`0.512 board port opened`,
/// `2.115 board firmware started`), and at the start of each timed fault (`2.000 fault
/// stall`), each with its emulator time in seconds.
/// How the emulated parts behave as they come out of the box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Parts {
    /// The board's bootloader time after its port opens (an Uno's DTR reset); zero: no reset.
    pub boot: Duration,
    /// No firmware answers at all.
    pub silent: bool,
    /// The board is outside the emulator; its outputs come on stdin.
    pub external: bool,
    /// The IMU has its factory settings (a WT901: 9600 baud, 10 Hz, no quaternion), rather
    /// than quaternion and angle at the loop's rate at `imu.baud`.
    pub imu_factory: bool,
}

/// Write the plant's true and measured angles of every tick to `path`, a few times a second
/// (`time_s,live,<joint>_true_rad,<joint>_measured_rad,...`, `time_s` since the first
/// tick), until the emulator stops.
fn log_plant(
    path: &std::path::Path,
    joints: Vec<String>,
    track: std::sync::Arc<std::sync::Mutex<TruthTrack>>,
) -> std::io::Result<()> {
    let mut file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let columns: Vec<String> =
        joints.iter().flat_map(|j| [format!("{j}_true_rad"), format!("{j}_measured_rad")]).collect();
    writeln!(file, "time_s,live,{}", columns.join(","))?;
    file.flush()?;
    track.lock().unwrap_or_else(std::sync::PoisonError::into_inner).keep = true;
    std::thread::spawn(move || {
        let mut first = None;
        loop {
            std::thread::sleep(Duration::from_millis(200));
            let taken = std::mem::take(&mut track.lock().unwrap_or_else(std::sync::PoisonError::into_inner).taken);
            for (at, truth, measured, live) in taken {
                let t = at.duration_since(*first.get_or_insert(at)).as_secs_f64();
                let _ = write!(file, "{t},{live}");
                for (a, b) in truth.iter().zip(&measured) {
                    let _ = write!(file, ",{a},{b}");
                }
                let _ = writeln!(file);
            }
            if file.flush().is_err() {
                return;
            }
        }
    });
    Ok(())
}

/// The emulated Motive: where it listens for NatNet requests, whether it also streams to a
/// multicast group, its NatNet version, its frame rate, and the file of the frames it sends.
#[derive(Clone, Debug)]
pub(crate) struct Mocap {
    pub at: std::net::SocketAddrV4,
    pub group: Option<std::net::SocketAddrV4>,
    pub version: natnet::Version,
    pub rate_hz: f64,
    pub log: Option<std::path::PathBuf>,
    /// Where its take goes, as Motive's CSV export.
    pub take: Option<std::path::PathBuf>,
    /// From a frame's mid-exposure to its transmission, as Motive stamps it.
    pub latency: Duration,
    /// How much faster the server's clock runs than the host's, in parts per million.
    pub drift_ppm: f64,
    /// The share of frames in which one body is occluded (in runs of six frames).
    pub occlusion: f64,
    /// Each body's orientation noise, a turn of this SD (rad) about a random axis.
    pub noise_rad: f64,
    /// The server stops (sends and answers nothing) this long after it started.
    pub stop_after: Option<Duration>,
}

/// Where the server's clock stood when the emulator started: Motive has been running for
/// a while, so its clock and the host's differ by far more than a latency.
const SERVER_CLOCK_AT_START_S: f64 = 1234.5;

/// Frames in a run of occlusion (a hand passing in front of a body, 50 ms at 120 Hz).
const OCCLUSION_RUN: u32 = 6;

pub(crate) fn run(
    case: &Case,
    faults: Faults,
    board: Parts,
    hand: Option<Stroke>,
    heading_rad: f64,
    mocap: Option<Mocap>,
    plant_log: Option<&std::path::Path>,
) -> std::io::Result<()> {
    let params = match &case.backend {
        BackendPlan::Plant { params, .. } => PlantParams::clone(params),
        // The paper's mannequin plays the shoulder; any other robot is its joints' models.
        BackendPlan::Hardware(_) | BackendPlan::Plugin { .. } => {
            let preset = if softtrack_api::is_shoulder(&case.robot) { Preset::Mannequin } else { Preset::Linear };
            PlantParams::preset(preset, &case.robot)
        }
    };
    let hw = match &case.backend {
        BackendPlan::Hardware(hw) => HardwareConfig::clone(hw),
        BackendPlan::Plant { .. } | BackendPlan::Plugin { .. } => default_hardware(),
    };
    let boards = hw
        .boards()
        .map(|(_, b)| match b.protocol {
            _ if board.external => {
                let external = ExternalBoard::new(b.pumps.len(), b.valves.len());
                follow_stdin(external.outputs.clone());
                BoardSide::External(external)
            }
            Protocol::Firmata => {
                let mut state = FirmataBoardState::new(b.pin_map());
                state.boot = board.boot;
                state.silent = board.silent;
                BoardSide::Firmata(state)
            }
            Protocol::Line => {
                let mut state = LineBoardState::new(b.pumps.len(), b.valves.len()).with_adc(LINE_BOARD_ADC);
                state.boot = board.boot;
                if board.silent {
                    state.mute_from = Some(Duration::ZERO);
                }
                BoardSide::Line(state)
            }
        })
        .collect();
    let mut plant = Plant::new(params, &case.robot, case.period_s);
    plant.reset(&case.initial_rad, 0).map_err(std::io::Error::other)?;
    let period = Duration::from_secs_f64(case.period_s);
    let wiring =
        hw.wiring(&case.robot).map_err(|(key, why)| std::io::Error::other(format!("backend.hardware.{key} {why}")))?;
    let mut emulator = Emulator::new(plant, Rig::facing(heading_rad), boards, wiring, period, faults);
    emulator.hand = hand;
    emulator.second_imu = hw.second_imu.is_some();
    emulator.sensor = Sensor::new(if board.imu_factory {
        SensorSettings::factory()
    } else {
        SensorSettings::ready(hw.imu.as_ref().map_or(115_200, |i| i.baud), 1.0 / case.period_s)
    });
    emulator.named =
        hw.imus.values().map(|i| Sensor::new(SensorSettings::ready(i.baud, 1.0 / case.period_s))).collect();
    let natnet = match mocap {
        Some(m) => {
            let scene = MocapScene { rig: emulator.rig, joints: case.robot.iter().map(|j| j.name.clone()).collect() };
            Some(serve_natnet(&m, scene, emulator.truth.clone())?)
        }
        None => None,
    };
    if let Some(path) = plant_log {
        let names: Vec<String> = case.robot.iter().map(|j| j.name.clone()).collect();
        log_plant(path, names, emulator.truth.clone())?;
    }
    let stop = AtomicBool::new(false);
    let mut safe = None;
    // One line per port, named by its table under [backend.hardware], then `ready`.
    let tables: Vec<String> = hw.boards().map(|(table, _)| table).collect();
    let mut imu_tables: Vec<String> = Vec::new();
    if emulator.plays_pacing_imu() {
        imu_tables.push("imu".into());
        imu_tables.extend(hw.second_imu.as_ref().map(|_| "second_imu".into()));
    }
    imu_tables.extend(hw.imus.keys().map(|name| format!("imus.{name}")));
    let ready = |imus: &[String], boards: &[String]| {
        if let Some(at) = natnet {
            say(format_args!("natnet {at}"));
        }
        for (table, path) in imu_tables.iter().zip(imus).chain(tables.iter().zip(boards)) {
            say(format_args!("{table} {path}"));
        }
        say(format_args!("ready"));
    };
    serve_on_ptys(&mut emulator, &stop, ready, |t, report| match report {
        Report::Fault(name) => say(format_args!("{:.3} fault {name}", t.as_secs_f64())),
        Report::Outputs(o) if safe != Some(o.is_safe()) => {
            safe = Some(o.is_safe());
            let state = if o.is_safe() { "safe" } else { "live" };
            say(format_args!("{:.3} board {state}", t.as_secs_f64()));
        }
        Report::Outputs(_) => {}
        Report::Board(i, what) => say(format_args!("{:.3} {} {what}", t.as_secs_f64(), tables[i])),
    })
}

/// Start the emulated Motive on its own thread: it answers requests as they come and sends
/// a frame of `scene`'s bodies every `1 / rate_hz` s by its own clock (as a camera system
/// does, unsynchronised with the rig): the bodies at the true angles of the frame's
/// mid-exposure, interpolated between the plant's ticks, sent `latency` later, with the
/// mocap's noise and occlusions, each body of each frame logged as sent
/// (`frame,time_s,id,name,x,y,z,qx,qy,qz,qw,tracked`, `time_s` the mid-exposure on the
/// server's clock). Returns where it listens.
fn serve_natnet(
    mocap: &Mocap,
    scene: MocapScene,
    truth: std::sync::Arc<std::sync::Mutex<TruthTrack>>,
) -> std::io::Result<std::net::SocketAddr> {
    let bodies = scene.bodies();
    let mut server = Server::bind(mocap.at, mocap.group, &bodies, mocap.version).map_err(std::io::Error::other)?;
    let at = server.local_addr()?;
    let mut log = match &mocap.log {
        Some(path) => {
            let mut file = std::io::BufWriter::new(std::fs::File::create(path)?);
            writeln!(file, "frame,time_s,id,name,x,y,z,qx,qy,qz,qw,tracked")?;
            Some(file)
        }
        None => None,
    };
    let mut take = match &mocap.take {
        Some(path) => {
            let named: Vec<(i32, String)> = bodies.iter().map(|b| (b.id, b.name.clone())).collect();
            Some(softtrack_hardware::take::TakeWriter::create(path, &named, mocap.rate_hz, 0)?)
        }
        None => None,
    };
    let m = mocap.clone();
    let period = Duration::from_secs_f64(1.0 / m.rate_hz);
    std::thread::spawn(move || {
        let start = std::time::Instant::now();
        let mut noise = Noise(0x9E37_79B9_7F4A_7C15);
        let mut occluded: Option<(usize, u32)> = None;
        for n in 0u32.. {
            let mid = start + period * n;
            if let Some(wait) = (mid + m.latency).checked_duration_since(std::time::Instant::now()) {
                std::thread::sleep(wait);
            }
            if m.stop_after.is_some_and(|s| start.elapsed() >= s) {
                return;
            }
            if server.poll().is_err() {
                return;
            }
            let Some(theta) = truth.lock().unwrap_or_else(std::sync::PoisonError::into_inner).at(mid) else { continue };
            let mut poses = scene.poses(&theta);
            for pose in &mut poses {
                noise.turn(pose, m.noise_rad);
            }
            // Runs of occlusion, each of one body, covering `occlusion` of the frames.
            occluded = match occluded {
                Some((body, left)) if left > 1 => Some((body, left - 1)),
                _ if noise.uniform() < m.occlusion / f64::from(OCCLUSION_RUN) => {
                    Some(((noise.uniform() * poses.len() as f64) as usize % poses.len(), OCCLUSION_RUN))
                }
                _ => None,
            };
            if let Some((body, _)) = occluded {
                // Motive clears the tracking-valid bit and sends no pose.
                let b = &mut poses[body];
                (b.params, b.position, b.orientation) = (0, [0.0; 3], [0.0, 0.0, 0.0, 1.0]);
            }
            let server_s = |at: std::time::Instant| {
                SERVER_CLOCK_AT_START_S + at.duration_since(start).as_secs_f64() * (1.0 + m.drift_ppm * 1e-6)
            };
            let t = server_s(mid);
            if let Some(w) = take.as_mut() {
                let pose = |b: &natnet::RigidBody| {
                    b.tracking_valid().then(|| (b.position.map(f64::from), b.orientation.map(f64::from)))
                };
                let _ = w.frame(u64::from(n), &poses.iter().map(pose).collect::<Vec<_>>());
            }
            let frame = mocap_frame(n as i32, t, server_s(mid + m.latency), poses);
            if server.send(&frame).is_err() {
                return;
            }
            if let Some(file) = log.as_mut() {
                for b in &frame.rigid_bodies {
                    let name = &bodies.iter().find(|x| x.id == b.id).expect("a body of the scene").name;
                    let [x, y, z] = b.position;
                    let [qx, qy, qz, qw] = b.orientation;
                    let _ = writeln!(
                        file,
                        "{n},{t},{},{name},{x},{y},{z},{qx},{qy},{qz},{qw},{}",
                        b.id,
                        b.tracking_valid()
                    );
                }
                let _ = file.flush();
            }
        }
    });
    Ok(at)
}

/// The emulated Motive's noise: a xorshift, so that a take is the same every run.
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A standard normal draw (Box-Muller).
    fn normal(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * self.uniform()).cos()
    }

    /// Turn `body` by a rotation of SD `sd_rad` about each axis.
    fn turn(&mut self, body: &mut natnet::RigidBody, sd_rad: f64) {
        if sd_rad <= 0.0 {
            return;
        }
        let [x, y, z, w] = body.orientation.map(f64::from);
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
        let e = nalgebra::Vector3::new(self.normal(), self.normal(), self.normal()) * sd_rad;
        let q = q * nalgebra::UnitQuaternion::from_scaled_axis(e);
        body.orientation = [q.i as f32, q.j as f32, q.k as f32, q.w as f32];
    }
}

/// A NatNet frame with `bodies`: mid-exposure at `t_s` on the server's clock, received from
/// the cameras 1 ms before its transmission at `transmit_s`.
fn mocap_frame(n: i32, t_s: f64, transmit_s: f64, bodies: Vec<natnet::RigidBody>) -> natnet::FrameOfData {
    let ticks = |s: f64| (s * softtrack_hardware::natnet::CLOCK_HZ as f64).round() as u64;
    let empty = || natnet::RawSection { count: 0, payload: Vec::new() };
    natnet::FrameOfData {
        frame_number: n,
        marker_sets: Vec::new(),
        other_markers: Vec::new(),
        rigid_bodies: bodies,
        skeletons: empty(),
        assets: empty(),
        labeled_markers: Vec::new(),
        force_plates: empty(),
        devices: empty(),
        timing: natnet::FrameTiming {
            timecode: 0,
            timecode_subframe: 0,
            timestamp: t_s,
            camera_mid_exposure: ticks(t_s),
            camera_data_received: ticks(t_s.max(transmit_s - 0.001)),
            transmit: ticks(transmit_s),
            precision_timestamp_secs: 0,
            precision_timestamp_fractional_secs: 0,
        },
        params: 0,
    }
}

/// The analog channels of an emulated line board: the line-board firmware's four.
const LINE_BOARD_ADC: usize = 4;

/// Set `outputs` from each line on stdin that gives (at least) its pumps and valves, until stdin closes
/// (then the board is safe: whatever drove it is gone).
fn follow_stdin(outputs: std::sync::Arc<std::sync::Mutex<Outputs>>) {
    std::thread::spawn(move || {
        use std::io::BufRead;
        let set = |o: Outputs| *outputs.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = o;
        let (pumps, valves) = {
            let o = outputs.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            (o.pwm_percent.len(), o.vented.len())
        };
        for line in std::io::stdin().lock().lines().map_while(Result::ok) {
            // A board may have more outputs than the config drives (the line-board firmware
            // has four of each); only the first ones reach the arm.
            if let Some(mut o) = parse_pins(&line).filter(|o| o.pwm_percent.len() >= pumps && o.vented.len() >= valves)
            {
                o.pwm_percent.truncate(pumps);
                o.vented.truncate(valves);
                set(o);
            }
        }
        set(Outputs::safe(pumps, valves));
    });
}

/// `... pumps=425,0 valves=hold,vent`: duties in tenths of a percent (negative: a pin that
/// floats, so off), valves vented, holding, or floating (unpowered, so vented).
fn parse_pins(line: &str) -> Option<Outputs> {
    let field = |key: &str| line.split_whitespace().find_map(|w| w.strip_prefix(key));
    let pwm_percent = field("pumps=")?
        .split(',')
        .map(|p| p.parse::<i32>().ok().map(|t| f64::from(t.clamp(0, 1000)) / 10.0))
        .collect::<Option<Vec<f64>>>()?;
    let vented = field("valves=")?
        .split(',')
        .map(|v| match v {
            "vent" | "float" => Some(true),
            "hold" => Some(false),
            _ => None,
        })
        .collect::<Option<Vec<bool>>>()?;
    Some(Outputs { pwm_percent, vented })
}

#[cfg(test)]
mod tests {
    #[test]
    fn pins_are_read_as_the_harness_prints_them() {
        let o = super::parse_pins("out t_us=12 pumps=425,-1 valves=hold,float").unwrap();
        assert_eq!((o.pwm_percent, o.vented), (vec![42.5, 0.0], vec![false, true]));
        assert!(super::parse_pins("out t_us=12 pumps=4x valves=hold").is_none());
        assert!(super::parse_pins("rx t_us=12").is_none());
    }
}

/// A line on stdout, flushed: whoever reads it is watching the rig as it runs.
fn say(line: std::fmt::Arguments<'_>) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

fn default_hardware() -> HardwareConfig {
    let t: toml::Table = toml::from_str("imu.port = \"\"\nboard.port = \"\"").expect("literal TOML");
    t.try_into().expect("the defaults deserialise")
}
