//! The hardware backend against the emulator over pseudo-terminals: the same bytes a rig
//! would exchange, in real time.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};
use softtrack_api::{Backend, BackendError, Command, JointSpec, Sample};
use softtrack_hardware::backend::{Hardware, JointAngle, StartCheck, Wiring};
use softtrack_hardware::board::{FirmataBoard, FirmataBoardState, Outputs, PinMap, ValvePin};
use softtrack_hardware::emulator::{BoardSide, Emulator, Faults, Report, Rig};
use softtrack_hardware::imu::ImuLimits;
use softtrack_hardware::kinematics::OrientationMapping;
use softtrack_plant::{JointModel, Plant, PlantParams, Preset};

const G1: JointModel =
    JointModel { gamma0: 0.0005725, gamma1: 0.05725, gamma2: 0.044, min_rad: 0.1745, max_rad: 1.3963 };
const G2: JointModel =
    JointModel { gamma0: 0.0003665, gamma1: 0.213, gamma2: 0.04079, min_rad: 0.1745, max_rad: 0.5585 };
const PERIOD: Duration = Duration::from_millis(10);
/// The safe state must reach the board within this after `safe_stop` returns: the next
/// emulator period reads it, so two periods and scheduling slack.
const SAFE_DEADLINE: Duration = Duration::from_millis(100);
const START_CHECK: StartCheck =
    StartCheck { tolerance_rad: 0.05, hold: Duration::from_millis(300), timeout: Duration::from_millis(2500) };

/// The shoulder's joints on pumps and valves 0 and 1, their angles from its kinematics.
fn shoulder_wiring() -> Vec<Wiring> {
    (0..2).map(|i| Wiring { pump: i, valve: i, angle: JointAngle::Shoulder(i) }).collect()
}

fn pins() -> PinMap {
    PinMap {
        pumps: vec![9, 10],
        valves: vec![ValvePin { pin: 7, vent_high: false }, ValvePin { pin: 8, vent_high: false }],
    }
}

struct EmulatedRig {
    stop: Arc<AtomicBool>,
    seen: Arc<Mutex<Vec<(Instant, Outputs)>>>,
    thread: Option<JoinHandle<std::io::Result<()>>>,
    imu_path: String,
    board_path: String,
}

impl EmulatedRig {
    fn start(faults: Faults) -> EmulatedRig {
        let (mut imu_master, imu_slave) = TTYPort::pair().unwrap();
        let (mut board_master, board_slave) = TTYPort::pair().unwrap();
        let (imu_path, board_path) = (imu_slave.name().unwrap(), board_slave.name().unwrap());
        // Keep the slaves open until the host has opened its own ends, so the masters never
        // see a pseudo-terminal with nobody on the other side.
        board_master.set_timeout(Duration::ZERO).unwrap();
        imu_master.set_timeout(Duration::ZERO).unwrap();
        let shoulder: Vec<JointSpec> = [G1, G2]
            .iter()
            .zip(softtrack_api::SHOULDER)
            .map(|(m, n)| JointSpec { name: n.into(), model: *m })
            .collect();
        let mut plant = Plant::new(PlantParams::preset(Preset::Mannequin, &shoulder), &shoulder, PERIOD.as_secs_f64());
        plant.reset(&[0.2, 0.2], 1).unwrap();
        let mut emu = Emulator::new(
            plant,
            Rig::facing(0.4),
            vec![BoardSide::Firmata(FirmataBoardState::new(pins()).without_reset())],
            shoulder_wiring(),
            PERIOD,
            faults,
        );
        let stop = Arc::new(AtomicBool::new(false));
        let seen = Arc::new(Mutex::new(Vec::new()));
        let (s, v) = (stop.clone(), seen.clone());
        let thread = std::thread::spawn(move || {
            let _keep = (imu_slave, board_slave);
            emu.serve(vec![imu_master], vec![board_master], &s, |_, report| {
                if let Report::Outputs(o) = report {
                    v.lock().unwrap().push((Instant::now(), o.clone()))
                }
            })
        });
        EmulatedRig { stop, seen, thread: Some(thread), imu_path, board_path }
    }

    fn backend(&self) -> Hardware<TTYPort, FirmataBoard<TTYPort>> {
        let imu = serialport::new(&self.imu_path, 115_200).timeout(Duration::from_millis(5)).open_native().unwrap();
        let board = serialport::new(&self.board_path, 57_600).timeout(Duration::from_millis(5)).open_native().unwrap();
        let limits = ImuLimits { silence: Duration::from_millis(200), max_repeats: 50 };
        Hardware::connect(
            Some((imu, limits)),
            FirmataBoard::new(board, pins()),
            OrientationMapping::default(),
            shoulder_wiring(),
            (2, 2),
            PERIOD,
            START_CHECK,
        )
        .unwrap()
    }

    /// When the emulator first saw the safe state at or after `since`.
    fn safe_at(&self, since: Instant) -> Option<Instant> {
        let deadline = Instant::now() + SAFE_DEADLINE * 3;
        while Instant::now() < deadline {
            let seen = self.seen.lock().unwrap();
            if let Some((t, _)) = seen.iter().find(|(t, o)| *t >= since && o.is_safe()) {
                return Some(*t);
            }
            drop(seen);
            std::thread::sleep(Duration::from_millis(2));
        }
        None
    }
}

impl Drop for EmulatedRig {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The rig's next sample.
fn read(hw: &mut impl Backend) -> Result<Sample, BackendError> {
    let mut s = Sample::new(2);
    hw.read(&mut s)?;
    Ok(s)
}

#[test]
fn drives_the_emulated_arm_and_safe_stop_reaches_the_board_in_time() {
    let rig = EmulatedRig::start(Faults::default());
    let mut hw = rig.backend();
    hw.reset(&[0.2, 0.2], 0).unwrap();
    let first = read(&mut hw).unwrap();
    assert!((first.joints[0].angle - 0.2).abs() < 2e-3, "{first:?}");
    let mut last = first;
    for _ in 0..150 {
        last = read(&mut hw).unwrap();
        hw.write(&Command { pwm_percent: vec![80.0, 0.0] }).unwrap();
    }
    assert!(last.joints[0].angle > 0.2 + 1e-3, "AB/AD should rise under 80 %: {last:?}");
    assert!(last.time_s > 1.0 && last.time_s < 3.0, "paced by the 100 Hz stream: {}", last.time_s);
    {
        let seen = rig.seen.lock().unwrap();
        assert!(seen.iter().any(|(_, o)| (o.pwm_percent[0] - 80.0).abs() < 0.5 && o.vented == [false, false]));
    }
    let asked = Instant::now();
    hw.safe_stop().unwrap();
    let at = rig.safe_at(asked).expect("the safe state reached the emulator");
    assert!(at - asked < SAFE_DEADLINE, "took {:?}", at - asked);
}

#[test]
fn a_stalled_imu_is_a_sensor_fault_and_the_safe_state_still_gets_through() {
    let rig = EmulatedRig::start(Faults { stall_after_s: Some(0.5), ..Faults::default() });
    let mut hw = rig.backend();
    hw.reset(&[0.2, 0.2], 0).unwrap();
    let err = loop {
        match read(&mut hw) {
            Ok(_) => hw.write(&Command { pwm_percent: vec![50.0, 50.0] }).unwrap(),
            Err(e) => break e,
        }
    };
    assert!(err.to_string().contains("no valid IMU frame"), "{err}");
    let asked = Instant::now();
    hw.safe_stop().unwrap();
    let at = rig.safe_at(asked).expect("the safe state reached the emulator");
    assert!(at - asked < SAFE_DEADLINE, "took {:?}", at - asked);
}

#[test]
fn the_next_trial_starts_only_once_the_arm_is_back_at_the_start() {
    let rig = EmulatedRig::start(Faults::default());
    let mut hw = rig.backend();
    hw.reset(&[0.2, 0.2], 0).unwrap();
    // Up past the tolerance: the slow AB/AD actuator takes a second or two at full drive.
    let up = loop {
        let a = read(&mut hw).unwrap().joints[0].angle;
        if a > 0.2 + 1.5 * START_CHECK.tolerance_rad {
            break a;
        }
        hw.write(&Command { pwm_percent: vec![100.0, 0.0] }).unwrap();
    };
    hw.safe_stop().unwrap();
    let asked = Instant::now();
    hw.reset(&[0.2, 0.2], 1).unwrap();
    // The vented arm has to fall back 0.1 rad or more, then hold still.
    assert!(asked.elapsed() >= START_CHECK.hold, "reset returned after {:?} from {up}", asked.elapsed());
    eprintln!("back from {up} rad in {:?}", asked.elapsed());
    let back = read(&mut hw).unwrap().joints[0].angle;
    assert!((back - 0.2).abs() < START_CHECK.tolerance_rad, "{back}");
}

#[test]
fn a_sensor_that_slipped_keeps_the_next_trial_from_starting() {
    let rig = EmulatedRig::start(Faults { slip_after_s: Some(0.3), ..Faults::default() });
    let mut hw = rig.backend();
    hw.reset(&[0.2, 0.2], 0).unwrap();
    // Valves closed, pumps off: the board is live, which starts the emulator's fault clock.
    let slipped = loop {
        let a = read(&mut hw).unwrap().joints[0].angle;
        if a > 0.6 {
            break a;
        }
        hw.write(&Command { pwm_percent: vec![0.0, 0.0] }).unwrap();
    };
    hw.safe_stop().unwrap();
    let err = hw.reset(&[0.2, 0.2], 1).unwrap_err();
    assert!(matches!(err, softtrack_api::BackendError::NotReady(_)), "{err} after a slip to {slipped}");
    assert!(err.to_string().contains("did not come back"), "{err}");
}
