//! The line-board firmware (firmware/line-board) built with avr-gcc and run on a simulated
//! ATmega328P in simavr, its UART bridged to a pseudo-terminal, driven by softtrack's own
//! line-protocol driver. What the board does is read off the simulated chip's registers by
//! the harness (firmware/line-board/sim/harness.c), in simulated time.
//!
//! Needs avr-gcc, avr-libc, simavr and libsimavr-dev (Debian packages), which .ci/run
//! installs; on a machine without them these tests say so on stderr and do nothing.

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use softtrack_hardware::board::{Board, LineBoard, Outputs};

use crate::hardware::{PU_TOLERANCE, SHORT};
use crate::util::{Emulated, Run, TempDir, root, run_experiment};

/// The firmware and the harness, built once per test process; `None` without the tools.
fn build() -> Option<PathBuf> {
    static BUILT: std::sync::OnceLock<Option<PathBuf>> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            let have = |cmd: &str| Command::new(cmd).arg("--version").output().is_ok_and(|o| o.status.success());
            if !have("avr-gcc") || !std::path::Path::new("/usr/include/simavr/sim_avr.h").exists() {
                eprintln!(
                    "firmware tests skipped: they need avr-gcc, avr-libc, simavr and libsimavr-dev \
                     (apt-get install gcc-avr avr-libc simavr libsimavr-dev; .ci/run does)"
                );
                return None;
            }
            let out = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("line-board");
            let make = Command::new("make")
                .arg("-C")
                .arg(root().join("firmware/line-board"))
                .arg(format!("BUILD={}", out.display()))
                .args(["sim", "test"])
                .output()
                .expect("make runs");
            assert!(
                make.status.success(),
                "building the firmware failed:\n{}{}",
                String::from_utf8_lossy(&make.stdout),
                String::from_utf8_lossy(&make.stderr)
            );
            Some(out)
        })
        .clone()
}

/// One harness process: the simulated board, and every line it printed.
struct Sim {
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    pty: String,
    /// One simulation at a time: each is held to the wall clock, and one that falls behind
    /// on a busy machine answers late.
    _turn: std::sync::MutexGuard<'static, ()>,
}

impl Sim {
    fn start(elf: &str) -> Option<Sim> {
        static TURN: Mutex<()> = Mutex::new(());
        let dir = build()?;
        let turn = TURN.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut child = Command::new(dir.join("simavr-harness"))
            .arg(dir.join(elf))
            .arg("120")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("the harness starts");
        let lines = Arc::new(Mutex::new(Vec::new()));
        let stdout = child.stdout.take().unwrap();
        let sink = lines.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                sink.lock().unwrap().push(line);
            }
        });
        let mut sim = Sim { child, lines, pty: String::new(), _turn: turn };
        let pty = sim.wait_for("pty ", Duration::from_secs(10)).expect("the harness prints its pty");
        sim.pty = pty.trim_start_matches("pty ").to_string();
        Some(sim)
    }

    fn lines(&self) -> Vec<String> {
        self.lines.lock().unwrap().clone()
    }

    /// The first line starting with `prefix` printed from index `from` on, waiting for it.
    fn wait_from(&self, from: usize, prefix: &str, timeout: Duration) -> Option<(usize, String)> {
        self.wait_until(from, |l| l.starts_with(prefix), timeout)
    }

    /// The first line that `pred` holds for, printed from index `from` on, waiting for it.
    fn wait_until(&self, from: usize, pred: impl Fn(&str) -> bool, timeout: Duration) -> Option<(usize, String)> {
        let begin = Instant::now();
        loop {
            if let Some(found) = self.lines().into_iter().enumerate().skip(from).find(|(_, l)| pred(l)) {
                return Some(found);
            }
            if begin.elapsed() > timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn wait_for(&self, prefix: &str, timeout: Duration) -> Option<String> {
        self.wait_from(0, prefix, timeout).map(|(_, l)| l)
    }

    fn port(&self) -> serialport::TTYPort {
        serialport::new(&self.pty, 115_200).timeout(Duration::from_millis(5)).open_native().expect("the pty opens")
    }

    /// softtrack's driver for a board of two pumps and two valves, watchdog 200 ms.
    fn driver(&self) -> LineBoard<serialport::TTYPort> {
        self.driver_of(2, 2, Duration::from_millis(200))
    }

    fn driver_of(&self, pumps: usize, valves: usize, watchdog: Duration) -> LineBoard<serialport::TTYPort> {
        LineBoard::new(self.port(), watchdog, pumps, valves).on_port(&self.pty, Duration::from_secs(5))
    }

    /// Put `mv` millivolts on analog pin `channel`.
    fn set_adc(&mut self, channel: usize, mv: u32) {
        let stdin = self.child.stdin.as_mut().expect("the harness's stdin");
        writeln!(stdin, "adc {channel} {mv}").and_then(|()| stdin.flush()).expect("the harness reads its stdin");
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The simulated time of a harness line, in µs.
fn t_us(line: &str) -> u64 {
    let t = line.split_whitespace().find_map(|w| w.strip_prefix("t_us=")).expect("a time");
    t.parse().unwrap()
}

fn outputs(pumps: [f64; 2], vented: [bool; 2]) -> Outputs {
    Outputs { pwm_percent: pumps.to_vec(), vented: vented.to_vec() }
}

/// `body*XX\n`.
fn framed(body: &str) -> String {
    format!("{body}*{:02X}\n", body.bytes().fold(0, |x, b| x ^ b))
}

/// Drive `board` at 100 Hz for `seconds`, every cycle acknowledged.
fn drive(sim: &Sim, board: &mut impl Board, out: &Outputs, seconds: f64) {
    let begin = Instant::now();
    while begin.elapsed().as_secs_f64() < seconds {
        if let Err(e) = board.apply(out) {
            let lag: Vec<String> = sim.lines().into_iter().filter(|l| l.starts_with("lag ")).collect();
            panic!("a heartbeat was not acknowledged in time: {e}; the simulation's lag: {lag:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// All four pumps (Timer1's and Timer2's outputs) and all four valves, driven through
/// softtrack's driver and read off the chip's registers; and the voltages the harness puts on
/// A0 to A3 come back in the ADC line after each ACK, as the datasheet converts them,
/// 1024 · V / AVcc. The voltages are ones where simavr's conversion, 1023 · V / AVcc, gives
/// the same count, so the test does not depend on that quirk of the simulator.
#[test]
fn the_firmware_drives_four_pumps_and_four_valves_and_reports_the_adc_values_the_harness_set() {
    let Some(mut sim) = Sim::start("line-board.elf") else { return };
    let millivolts = [1000u32, 1234, 3300, 4321];
    for (channel, &mv) in millivolts.iter().enumerate() {
        sim.set_adc(channel, mv);
    }
    let datasheet: Vec<u16> = millivolts.iter().map(|&mv| (mv * 1024 / 5000) as u16).collect();
    assert_eq!(datasheet, [204, 252, 675, 884]);
    // A watchdog of 1 s: this test drives and reads, the heartbeat's timing is the other
    // tests' (a loaded 2-core CI machine once held an acknowledgement for 202 ms).
    let mut board = sim.driver_of(4, 4, Duration::from_secs(1));
    board.connect().expect("the firmware answers SAFE with HELLO");
    assert_eq!(board.hello(), Some((2, 4, 4, 4)));
    let from = sim.lines().len();
    let out = Outputs { pwm_percent: vec![42.5, 100.0, 42.5, 7.3], vented: vec![false, true, false, true] };
    drive(&sim, &mut board, &out, 0.5);
    // Timer2 has 255 steps: 42.5 % is 108 of them (42.4 %), 7.3 % is 19 (7.5 %).
    sim.wait_until(from, |l| l.ends_with("pumps=425,1000,424,75 valves=hold,vent,hold,vent"), Duration::from_secs(1))
        .unwrap_or_else(|| panic!("every pump and valve as asked: {:?}", &sim.lines()[from..]));
    assert_eq!(board.adc(), datasheet);
    // A voltage that changes is in the next readings: each channel is at most 4 ms old.
    sim.set_adc(2, 0);
    drive(&sim, &mut board, &out, 0.2);
    assert_eq!(board.adc(), [204, 252, 0, 884]);
    let from = sim.lines().len();
    let off = Outputs { pwm_percent: vec![0.0; 4], vented: vec![true, false, true, false] };
    drive(&sim, &mut board, &off, 0.3);
    sim.wait_until(from, |l| l.ends_with("pumps=0,0,0,0 valves=vent,hold,vent,hold"), Duration::from_secs(1))
        .expect("every pump off, valves 1 and 3 holding");
    board.safe_state().unwrap();
}

#[test]
fn the_line_board_firmware_boots_vented_and_answers_softtracks_driver() {
    let Some(sim) = Sim::start("line-board.elf") else { return };
    // Every output at its safe level within the first instructions after reset, before
    // main and long before the HELLO.
    let boot = sim.wait_for("boot ", Duration::from_secs(5)).expect("the board boots vented");
    let cycles: u64 = boot.rsplit('=').next().unwrap().parse().unwrap();
    assert!(cycles < 200, "vented {cycles} cycles after reset: {boot}");
    let hello = sim.wait_for("tx ", Duration::from_secs(5)).expect("the board speaks");
    assert!(
        hello.ends_with(&framed("HELLO softtrack-line 2 pumps=4 valves=4 adc=4").trim_end().to_string()),
        "{hello}"
    );
    assert!(t_us(&hello) > t_us(&boot));
    let before: Vec<String> = sim.lines().into_iter().take_while(|l| !l.starts_with("tx ")).collect();
    for l in before.iter().filter(|l| l.starts_with("out ")) {
        let pumps = l.split_whitespace().find_map(|w| w.strip_prefix("pumps=")).unwrap();
        assert!(pumps.split(',').all(|p| p == "0" || p == "-1") && !l.contains("hold"), "driven before HELLO: {l}");
    }

    // The driver's handshake: SAFE until HELLO, then WDT.
    let mut board = sim.driver();
    board.connect().expect("the firmware answers SAFE with HELLO");
    assert_eq!(board.hello(), Some((2, 4, 4, 4)));

    // Outputs, read off Timer1's compare registers and the port registers.
    let from = sim.lines().len();
    drive(&sim, &mut board, &outputs([42.5, 100.0], [false, true]), 1.0);
    sim.wait_until(from, |l| l.ends_with("pumps=425,1000,0,0 valves=hold,vent,vent,vent"), Duration::from_secs(1))
        .expect("pump 0 at 42.5 %, pump 1 at 100 %, valve 0 holding, valve 1 vented");
    let from = sim.lines().len();
    drive(&sim, &mut board, &outputs([7.3, 0.0], [true, false]), 0.3);
    sim.wait_until(from, |l| l.ends_with("pumps=73,0,0,0 valves=vent,hold,vent,vent"), Duration::from_secs(1))
        .expect("pump 0 at 7.3 %, pump 1 off, valve 0 vented, valve 1 holding");
    drive(&sim, &mut board, &outputs([60.0, 20.0], [false, false]), 0.5);

    // The host goes quiet: the board vents by itself after watchdog_ms (200) without a line.
    let quiet = sim.lines().len();
    let (v, _) = sim
        .wait_until(quiet, |l| l.starts_with("tx ") && l.contains("VENTED watchdog"), Duration::from_secs(3))
        .expect("the board says VENTED watchdog");
    let lines = sim.lines();
    let safe = lines[quiet..]
        .iter()
        .find(|l| l.ends_with("pumps=0,0,0,0 valves=vent,vent,vent,vent"))
        .expect("every output safe");
    let last_heard = lines[..v].iter().rev().find(|l| l.starts_with("rx ")).expect("the last line heard");
    let after_ms = (t_us(safe) - t_us(last_heard)) as f64 / 1e3;
    eprintln!("firmware watchdog: vented {after_ms:.2} ms after the last line reached the board (watchdog 200 ms)");
    // The board counts from the end of the last line, which takes up to 4 ms on the wire
    // after it reached the UART, and checks each ms: within 200 ms plus one 10 ms period.
    assert!(
        (200.0..=210.0).contains(&after_ms),
        "vented {after_ms} ms after the last line; watchdog 200 ms, period 10 ms"
    );
    let err = board.apply(&outputs([10.0, 10.0], [false, false])).unwrap_err().to_string();
    assert!(err.contains("the board vented by itself: watchdog"), "{err}");

    // SAFE, from a driver on a fresh link: every output safe, and HELLO again.
    drop(board);
    let mut board = sim.driver();
    board.connect().unwrap();
    drive(&sim, &mut board, &outputs([30.0, 30.0], [false, false]), 0.3);
    let mark = sim.lines().len();
    board.safe_state().unwrap();
    // (The last heartbeat's ACK may still come first.)
    sim.wait_until(mark, |l| l.starts_with("tx ") && l.contains("HELLO softtrack-line 2"), Duration::from_secs(2))
        .expect("HELLO after SAFE");
    assert!(sim.lines()[mark..].iter().any(|l| l.ends_with("pumps=0,0,0,0 valves=vent,vent,vent,vent")));
    drop(board);

    // Bad lines are ignored: a wrong checksum, lower-case hex, an over-range duty; a pump the
    // board lacks is refused with ERR; a good heartbeat is still answered.
    let mut port = sim.port();
    let mark = sim.lines().len();
    // "PWM 0 50*7F", its checksum in lower case.
    let upper = framed("PWM 0 50");
    assert!(upper.ends_with("*7F\n"));
    let lower = upper.replace("*7F", "*7f");
    for bad in ["PWM 0 50.0*00\n".to_string(), lower, framed("PWM 0 150.0"), framed("VALVE 0 OPEN")] {
        port.write_all(bad.as_bytes()).unwrap();
    }
    port.write_all(framed("PWM 5 10.0").as_bytes()).unwrap();
    port.write_all(framed("HB 77").as_bytes()).unwrap();
    port.flush().unwrap();
    let (i, err) = sim.wait_from(mark, "tx ", Duration::from_secs(2)).expect("a reply");
    assert!(err.ends_with(framed("ERR no pump 5").trim_end()), "{err}");
    let (_, ack) = sim.wait_from(i + 1, "tx ", Duration::from_secs(2)).expect("an ACK");
    assert!(ack.ends_with(framed("ACK 77").trim_end()), "{ack}");
    std::thread::sleep(Duration::from_millis(50));
    let changed: Vec<String> = sim.lines()[mark..].iter().filter(|l| l.starts_with("out ")).cloned().collect();
    assert!(changed.is_empty(), "a bad line changed an output: {changed:?}");
}

#[test]
fn a_hung_main_loop_is_reset_by_the_chip_watchdog_and_boots_vented() {
    // A test build that stops its main loop on the line `HANG`, as a bug would.
    let Some(sim) = Sim::start("line-board-hang.elf") else { return };
    let mut board = sim.driver();
    board.connect().unwrap();
    drive(&sim, &mut board, &outputs([50.0, 50.0], [false, false]), 0.3);
    // The driver lets go of the port (its last heartbeat still fresh: the board's own
    // watchdog would take 200 ms), and the line goes out on a raw handle.
    drop(board);
    let mark = sim.lines().len();
    let mut port = sim.port();
    port.write_all(framed("HANG").as_bytes()).unwrap();
    port.flush().unwrap();
    let (r, reset) = sim.wait_from(mark, "reset ", Duration::from_secs(3)).expect("the chip resets");
    assert!(reset.ends_with("mcusr=0x08"), "not a watchdog reset: {reset}");
    let lines = sim.lines();
    let hang = lines[..r].iter().rev().find(|l| l.starts_with("rx ")).expect("the HANG line arrived");
    let last_beat = lines[..r].iter().rev().filter(|l| l.starts_with("rx ")).nth(1).expect("a heartbeat before it");
    let (b, boot) = sim.wait_from(r, "boot ", Duration::from_secs(2)).expect("it boots vented");
    let reset_ms = (t_us(&boot) - t_us(hang)) as f64 / 1e3;
    let since_beat_ms = (t_us(&boot) - t_us(last_beat)) as f64 / 1e3;
    eprintln!(
        "firmware chip watchdog: vented {reset_ms:.2} ms after the main loop hung (WDTO_60MS), \
         {since_beat_ms:.2} ms after the last heartbeat"
    );
    // The watchdog's 60 ms setting is 8K cycles of its 128 kHz oscillator, 64 ms; plus the
    // HANG line's time on the wire.
    assert!(reset_ms <= 80.0, "reset {reset_ms} ms after the hang");
    // The heartbeat watchdog (200 ms, in the hung loop) had no part in it: until the reset
    // the outputs stayed as they were.
    assert!(since_beat_ms < 200.0, "{since_beat_ms} ms after the last heartbeat");
    assert!(!lines[mark..r].iter().any(|l| l.starts_with("out ")), "an output changed before the reset");
    let (t, vented) = sim.wait_from(b, "tx ", Duration::from_secs(2)).expect("it says why");
    assert!(vented.ends_with(framed("VENTED chip-watchdog").trim_end()), "{vented}");
    let (_, hello) = sim.wait_from(t + 1, "tx ", Duration::from_secs(2)).expect("and HELLO");
    assert!(hello.contains("HELLO softtrack-line 2"), "{hello}");
    // And it is a board again.
    drop(port);
    let mut board = sim.driver();
    board.connect().expect("the reset board answers");
    drive(&sim, &mut board, &outputs([20.0, 0.0], [false, true]), 0.2);
}

#[test]
fn softtrack_probe_finds_the_simulated_board_and_prints_its_table() {
    let Some(sim) = Sim::start("line-board.elf") else { return };
    sim.wait_for("tx ", Duration::from_secs(5)).expect("the board speaks");
    let found = softtrack_hardware::probe::probe(&sim.pty).expect("the pty opens");
    assert_eq!(
        found.describe(),
        "a line-protocol board at 115200 baud: version 2, 4 pump(s), 4 valve(s), 4 analog channel(s)"
    );
    // What probe sent on the way (bytes at other bauds, Firmata's queries) left it vented.
    assert!(
        sim.lines()
            .iter()
            .rev()
            .find(|l| l.starts_with("out "))
            .unwrap()
            .ends_with("pumps=0,0,0,0 valves=vent,vent,vent,vent")
    );
}

/// q1 on the rig as the Firmata path runs it (tests/e2e/hardware.rs), with the line-board
/// firmware in simavr as the board: softtrack's driver talks to the simulated chip, and the
/// plant, in `softtrack emulate --external-board`, follows the pins the harness reads off it
/// and sends the IMU frames the host tracks with.
#[test]
fn q1_through_the_firmware_in_simavr_with_the_plant_as_the_arm() {
    let Some(sim) = Sim::start("line-board.elf") else { return };
    let board = [
        "backend.kind=hardware".to_string(),
        "backend.hardware.board.protocol=\"line\"".into(),
        format!("backend.hardware.board.port=\"{}\"", sim.pty),
        "backend.hardware.board.baud=115200".into(),
        "backend.hardware.board.pumps=[0, 1]".into(),
        "backend.hardware.board.valves=[{ pin = 0 }, { pin = 1 }]".into(),
        // 500 ms, not the 200 of the other tests: a simulation starved by the other tests of
        // this binary answers late, and this test is about the loop, not the watchdog.
        "backend.hardware.board.watchdog_ms=500".into(),
        "backend.hardware.imu.port=\"emulated\"".into(),
    ];
    let mut sets: Vec<String> = SHORT.iter().map(|s| s.to_string()).collect();
    sets.extend(board);
    let as_str: Vec<&str> = sets.iter().map(String::as_str).collect();
    let mut emulator = Emulated::start("q1.toml", &as_str, &["--external-board"]);
    // The pins, as the harness reads them off the chip, to the plant.
    let mut to_plant = emulator.stdin.take().unwrap();
    let lines = sim.lines.clone();
    std::thread::spawn(move || {
        let mut at = 0;
        loop {
            let new: Vec<String> = lines.lock().unwrap()[at..].to_vec();
            at += new.len();
            for l in new.iter().filter(|l| l.starts_with("out ")) {
                if writeln!(to_plant, "{l}").is_err() {
                    return;
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    });
    let imu = &emulator.ports.iter().find(|(t, _)| t == "imu").unwrap().1;
    sets.push(format!("backend.hardware.imu.port=\"{imu}\""));
    sets.push("backend.hardware.imu.silence_ms=1000".into());
    let tmp = TempDir::new("firmware-q1");
    let rig = run_experiment("q1.toml", &sets, &tmp);
    assert_eq!(rig.summary()["cases"][0]["completed"], 1, "{}", rig.stderr());
    let plant = run_experiment("q1.toml", &SHORT, &tmp);
    let u = |r: &Run| r.metric("q1", "abad", "u_mean_percent");
    let e = rig.metric("q1", "abad", "mean_error_rad");
    eprintln!(
        "q1 through the firmware: mean u {:.2} % (plant alone {:.2} %), steady-state mean error {:.2} mrad",
        u(&rig),
        u(&plant),
        e * 1e3
    );
    assert!((u(&rig) - u(&plant)).abs() < PU_TOLERANCE, "mean u: rig {} vs plant {}", u(&rig), u(&plant));
    assert!(e.abs() < 0.02, "rig steady-state mean error {e} rad");
    // The chip drove pump 0 and held valve 0 during the trial, and was left safe after it
    // by softtrack, not by its watchdog. The harness prints the chip's outputs from its own
    // thread as it sees them change, so the last change can be printed after softtrack has
    // exited (a clean-clone CI run on a loaded machine read the log before it).
    let safe = "pumps=0,0,0,0 valves=vent,vent,vent,vent";
    let last_out = |lines: &[String]| lines.iter().rev().find(|l| l.starts_with("out ")).cloned();
    let waited = Instant::now();
    while !last_out(&sim.lines()).is_some_and(|l| l.ends_with(safe)) && waited.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let lines = sim.lines();
    assert!(lines.iter().any(|l| l.starts_with("out ") && l.contains("valves=hold")), "valve 0 never held");
    let last = last_out(&lines).unwrap();
    assert!(last.ends_with(safe), "left {last}");
    assert!(!lines.iter().any(|l| l.contains("VENTED watchdog")), "the board's watchdog tripped mid-trial");
}
