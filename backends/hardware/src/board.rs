//! The pneumatic board: pumps driven by PWM, valves that hold pressure or vent. One trait,
//! two protocols: Firmata (any board running StandardFirmata) and the softtrack line protocol
//! (custom firmware with a heartbeat watchdog). Each host driver writes to any `Write`; the
//! board side of each protocol is here too, as a plain state machine, so the emulator and
//! the tests can check what a real board would have done with the bytes.

use std::io::Write;
use std::time::Duration;

use crate::firmata::{self, Message, PinMode};
use crate::line::{self, BoardLine, HostLine};

/// The state every pump and valve is asked to be in.
#[derive(Clone, Debug, PartialEq)]
pub struct Outputs {
    /// Duty per pump in percent, 0..100.
    pub pwm_percent: Vec<f64>,
    /// Per valve: true = open to atmosphere (vented), false = closed (holding pressure).
    pub vented: Vec<bool>,
}

impl Outputs {
    /// Every pump off, every valve vented.
    pub fn safe(pumps: usize, valves: usize) -> Outputs {
        Outputs { pwm_percent: vec![0.0; pumps], vented: vec![true; valves] }
    }

    pub fn is_safe(&self) -> bool {
        self.pwm_percent.iter().all(|&u| u == 0.0) && self.vented.iter().all(|&v| v)
    }
}

/// What drives the pumps and valves.
pub trait Board {
    /// Send the safe state, then whatever setup the protocol needs. Called once per link.
    fn connect(&mut self) -> std::io::Result<()>;
    /// Apply `outputs` (and, for the line protocol, beat the heartbeat).
    fn apply(&mut self, outputs: &Outputs) -> std::io::Result<()>;
    /// Every pump off, every valve vented.
    fn safe_state(&mut self) -> std::io::Result<()>;
}

impl<T: Board + ?Sized> Board for Box<T> {
    fn connect(&mut self) -> std::io::Result<()> {
        (**self).connect()
    }
    fn apply(&mut self, outputs: &Outputs) -> std::io::Result<()> {
        (**self).apply(outputs)
    }
    fn safe_state(&mut self) -> std::io::Result<()> {
        (**self).safe_state()
    }
}

/// Several boards as one, pumps and valves numbered across them in order: the first board's
/// pumps are 0, 1, …, the next board's follow. The paper's rig has one microcontroller per
/// actuator.
pub struct Boards {
    /// Each board with its number of pumps and valves.
    boards: Vec<(Box<dyn Board + Send>, usize, usize)>,
}

impl Boards {
    pub fn new(boards: Vec<(Box<dyn Board + Send>, usize, usize)>) -> Boards {
        Boards { boards }
    }

    /// Call `f` on every board, all of them even after one fails; the first error wins.
    fn each(&mut self, mut f: impl FnMut(&mut dyn Board, usize, usize) -> std::io::Result<()>) -> std::io::Result<()> {
        let (mut pump, mut valve, mut first_error) = (0, 0, None);
        for (board, pumps, valves) in &mut self.boards {
            if let Err(e) = f(board.as_mut(), pump, valve) {
                first_error.get_or_insert(e);
            }
            pump += *pumps;
            valve += *valves;
        }
        first_error.map_or(Ok(()), Err)
    }
}

impl Board for Boards {
    fn connect(&mut self) -> std::io::Result<()> {
        self.each(|b, _, _| b.connect())
    }

    fn apply(&mut self, outputs: &Outputs) -> std::io::Result<()> {
        let counts: Vec<(usize, usize)> = self.boards.iter().map(|(_, p, v)| (*p, *v)).collect();
        let mut k = 0;
        self.each(|b, pump, valve| {
            let (pumps, valves) = counts[k];
            k += 1;
            let slice = |v: &[f64]| v.get(pump..pump + pumps).map(<[f64]>::to_vec).unwrap_or_default();
            let mine = Outputs {
                pwm_percent: slice(&outputs.pwm_percent),
                vented: outputs.vented.get(valve..valve + valves).map(<[bool]>::to_vec).unwrap_or_default(),
            };
            b.apply(&mine)
        })
    }

    fn safe_state(&mut self) -> std::io::Result<()> {
        // Every board hears it, even when an earlier one has gone away.
        self.each(|b, _, _| b.safe_state())
    }
}

/// Which Firmata pins drive which pump and valve.
#[derive(Clone, Debug, PartialEq)]
pub struct PinMap {
    /// One PWM pin per pump.
    pub pumps: Vec<u8>,
    /// One digital pin per valve, and the level that vents it.
    pub valves: Vec<ValvePin>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValvePin {
    pub pin: u8,
    /// Whether driving the pin high opens the valve to atmosphere.
    pub vent_high: bool,
}

/// PWM percent to an 8-bit duty.
pub fn duty(percent: f64) -> u16 {
    (percent.clamp(0.0, 100.0) / 100.0 * 255.0).round() as u16
}

/// The host side of a board running StandardFirmata.
pub struct FirmataBoard<W: Write> {
    link: W,
    pins: PinMap,
    buf: Vec<u8>,
}

impl<W: Write> FirmataBoard<W> {
    pub fn new(link: W, pins: PinMap) -> Self {
        FirmataBoard { link, pins, buf: Vec::with_capacity(64) }
    }

    pub fn link(&self) -> &W {
        &self.link
    }

    fn send(&mut self, outputs: &Outputs) -> std::io::Result<()> {
        self.buf.clear();
        for (pin, &u) in self.pins.pumps.iter().zip(&outputs.pwm_percent) {
            Message::Analog { pin: *pin, value: duty(u) }.encode(&mut self.buf);
        }
        for (v, &vented) in self.pins.valves.iter().zip(&outputs.vented) {
            Message::SetDigitalPin { pin: v.pin, high: vented == v.vent_high }.encode(&mut self.buf);
        }
        self.link.write_all(&self.buf)?;
        self.link.flush()
    }
}

impl<W: Write> Board for FirmataBoard<W> {
    fn connect(&mut self) -> std::io::Result<()> {
        // Each pin's mode, each followed at once by its safe value, so that no output is
        // ever live in an unknown state; then the whole safe state once more.
        self.buf.clear();
        for &pin in &self.pins.pumps {
            Message::SetPinMode { pin, mode: PinMode::Pwm as u8 }.encode(&mut self.buf);
            Message::Analog { pin, value: 0 }.encode(&mut self.buf);
        }
        for v in &self.pins.valves {
            Message::SetPinMode { pin: v.pin, mode: PinMode::Output as u8 }.encode(&mut self.buf);
            Message::SetDigitalPin { pin: v.pin, high: v.vent_high }.encode(&mut self.buf);
        }
        self.link.write_all(&self.buf)?;
        self.safe_state()
    }

    fn apply(&mut self, outputs: &Outputs) -> std::io::Result<()> {
        self.send(outputs)
    }

    fn safe_state(&mut self) -> std::io::Result<()> {
        let safe = Outputs::safe(self.pins.pumps.len(), self.pins.valves.len());
        self.send(&safe)
    }
}

/// The host side of a board speaking the line protocol.
pub struct LineBoard<W: Write> {
    link: W,
    watchdog: Duration,
    seq: u32,
    buf: String,
}

impl<W: Write> LineBoard<W> {
    pub fn new(link: W, watchdog: Duration) -> Self {
        LineBoard { link, watchdog, seq: 0, buf: String::new() }
    }

    pub fn link(&self) -> &W {
        &self.link
    }
}

impl<W: Write> Board for LineBoard<W> {
    fn connect(&mut self) -> std::io::Result<()> {
        self.safe_state()?;
        let ms = u32::try_from(self.watchdog.as_millis()).unwrap_or(u32::MAX).clamp(20, 5000);
        self.link.write_all(HostLine::Watchdog { ms }.encode().as_bytes())?;
        self.link.flush()
    }

    fn apply(&mut self, outputs: &Outputs) -> std::io::Result<()> {
        self.buf.clear();
        for (pump, &u) in outputs.pwm_percent.iter().enumerate() {
            self.buf += &HostLine::Pwm { pump: pump as u8, percent: u.clamp(0.0, 100.0) }.encode();
        }
        for (valve, &vent) in outputs.vented.iter().enumerate() {
            self.buf += &HostLine::Valve { valve: valve as u8, vent }.encode();
        }
        self.seq = self.seq.wrapping_add(1);
        self.buf += &HostLine::Heartbeat { seq: self.seq }.encode();
        self.link.write_all(self.buf.as_bytes())?;
        self.link.flush()
    }

    fn safe_state(&mut self) -> std::io::Result<()> {
        self.link.write_all(HostLine::Safe.encode().as_bytes())?;
        self.link.flush()
    }
}

/// A board running StandardFirmata, as the emulator plays it: pin modes and levels.
#[derive(Clone, Debug)]
pub struct FirmataBoardState {
    parser: firmata::Parser,
    pins: PinMap,
    modes: [Option<u8>; 128],
    analog: [u16; 128],
    digital: [bool; 128],
}

impl FirmataBoardState {
    pub fn new(pins: PinMap) -> Self {
        FirmataBoardState {
            parser: firmata::Parser::new(),
            pins,
            modes: [None; 128],
            analog: [0; 128],
            digital: [false; 128],
        }
    }

    /// What the board says when the host opens the port.
    pub fn greeting() -> Vec<u8> {
        let mut v = Message::Version { major: 2, minor: 5 }.to_bytes();
        Message::Firmware { major: 2, minor: 5, name: "StandardFirmata.ino".into() }.encode(&mut v);
        v
    }

    /// Take bytes from the host; returns the board's replies.
    pub fn receive(&mut self, bytes: &[u8]) -> Vec<u8> {
        let mut replies = Vec::new();
        let (modes, analog, digital) = (&mut self.modes, &mut self.analog, &mut self.digital);
        self.parser.push(bytes, |m| match m {
            Message::SetPinMode { pin, mode } => modes[usize::from(pin)] = Some(mode),
            Message::Analog { pin, value } => analog[usize::from(pin)] = value,
            Message::SetDigitalPin { pin, high } => digital[usize::from(pin)] = high,
            Message::DigitalPort { port, mask } => {
                for i in 0..8 {
                    if let Some(d) = digital.get_mut(usize::from(port) * 8 + i) {
                        *d = mask & (1 << i) != 0;
                    }
                }
            }
            Message::Version { .. } => Message::Version { major: 2, minor: 5 }.encode(&mut replies),
            Message::Firmware { .. } => replies.extend(Self::greeting().into_iter().skip(3)),
            _ => {}
        });
        replies
    }

    /// The outputs as the hardware would drive them: a pump whose pin is not in PWM mode is
    /// off; a valve whose pin is not an output is at its power-on level, low.
    pub fn outputs(&self) -> Outputs {
        Outputs {
            pwm_percent: self
                .pins
                .pumps
                .iter()
                .map(|&p| {
                    let p = usize::from(p);
                    if self.modes[p] == Some(PinMode::Pwm as u8) {
                        f64::from(self.analog[p].min(255)) / 255.0 * 100.0
                    } else {
                        0.0
                    }
                })
                .collect(),
            vented: self
                .pins
                .valves
                .iter()
                .map(|v| {
                    let level = self.modes[usize::from(v.pin)] == Some(PinMode::Output as u8)
                        && self.digital[usize::from(v.pin)];
                    level == v.vent_high
                })
                .collect(),
        }
    }
}

/// A board with line-protocol firmware, as the emulator plays it, watchdog included.
#[derive(Clone, Debug)]
pub struct LineBoardState {
    splitter: line::LineSplitter,
    outputs: Outputs,
    watchdog: Duration,
    last_heard: Duration,
    /// Times the watchdog vented the board by itself.
    pub watchdog_trips: u64,
    /// Lines refused for their checksum or form.
    pub rejected: u64,
}

impl LineBoardState {
    pub fn new(pumps: usize, valves: usize) -> Self {
        LineBoardState {
            splitter: line::LineSplitter::default(),
            outputs: Outputs::safe(pumps, valves),
            watchdog: Duration::from_millis(200),
            last_heard: Duration::ZERO,
            watchdog_trips: 0,
            rejected: 0,
        }
    }

    pub fn greeting(&self) -> String {
        BoardLine::Hello {
            version: line::VERSION,
            pumps: self.outputs.pwm_percent.len() as u8,
            valves: self.outputs.vented.len() as u8,
        }
        .encode()
    }

    /// Take bytes from the host at board time `now`; returns the board's replies.
    pub fn receive(&mut self, bytes: &[u8], now: Duration) -> String {
        let mut replies = String::new();
        let mut lines = Vec::new();
        self.splitter.push(bytes, |l| lines.push(HostLine::parse(l)));
        for l in lines {
            let Ok(l) = l else {
                self.rejected += 1;
                continue;
            };
            self.last_heard = now;
            match l {
                HostLine::Pwm { pump, percent } => match self.outputs.pwm_percent.get_mut(usize::from(pump)) {
                    Some(u) => *u = percent,
                    None => replies += &BoardLine::Error { text: format!("no pump {pump}") }.encode(),
                },
                HostLine::Valve { valve, vent } => match self.outputs.vented.get_mut(usize::from(valve)) {
                    Some(v) => *v = vent,
                    None => replies += &BoardLine::Error { text: format!("no valve {valve}") }.encode(),
                },
                HostLine::Safe => {
                    self.go_safe();
                    replies += &self.greeting();
                }
                HostLine::Heartbeat { seq } => replies += &BoardLine::Ack { seq }.encode(),
                HostLine::Watchdog { ms } => self.watchdog = Duration::from_millis(u64::from(ms)),
            }
        }
        replies
    }

    /// Advance board time: past the watchdog with no valid line, vent by itself.
    pub fn tick(&mut self, now: Duration) -> Option<String> {
        if now.saturating_sub(self.last_heard) > self.watchdog && !self.outputs.is_safe() {
            self.go_safe();
            self.watchdog_trips += 1;
            return Some(BoardLine::Vented { reason: "watchdog".into() }.encode());
        }
        None
    }

    fn go_safe(&mut self) {
        self.outputs = Outputs::safe(self.outputs.pwm_percent.len(), self.outputs.vented.len());
    }

    pub fn outputs(&self) -> &Outputs {
        &self.outputs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pins() -> PinMap {
        PinMap {
            pumps: vec![9, 10],
            valves: vec![ValvePin { pin: 7, vent_high: false }, ValvePin { pin: 8, vent_high: true }],
        }
    }

    fn running() -> Outputs {
        Outputs { pwm_percent: vec![60.0, 35.5], vented: vec![false, false] }
    }

    /// A board that records what it was asked, and can be made to fail.
    struct Recording {
        seen: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
        name: &'static str,
        fail: bool,
    }

    impl Board for Recording {
        fn connect(&mut self) -> std::io::Result<()> {
            self.safe_state()
        }
        fn apply(&mut self, o: &Outputs) -> std::io::Result<()> {
            self.seen.lock().unwrap().push(format!("{} {:?} {:?}", self.name, o.pwm_percent, o.vented));
            if self.fail { Err(std::io::Error::from_raw_os_error(5)) } else { Ok(()) }
        }
        fn safe_state(&mut self) -> std::io::Result<()> {
            self.seen.lock().unwrap().push(format!("{} safe", self.name));
            if self.fail { Err(std::io::Error::from_raw_os_error(5)) } else { Ok(()) }
        }
    }

    #[test]
    fn two_boards_split_the_outputs_and_both_hear_the_safe_state_when_one_is_gone() {
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let board = |name, fail| Box::new(Recording { seen: seen.clone(), name, fail }) as Box<dyn Board + Send>;
        let mut both = Boards::new(vec![(board("a", true), 1, 1), (board("b", false), 2, 1)]);
        let outputs = Outputs { pwm_percent: vec![10.0, 20.0, 30.0], vented: vec![false, true] };
        assert!(both.apply(&outputs).is_err());
        assert!(both.safe_state().is_err());
        assert_eq!(*seen.lock().unwrap(), ["a [10.0] [false]", "b [20.0, 30.0] [true]", "a safe", "b safe"],);
    }

    #[test]
    fn firmata_connect_is_safe_before_anything_else() {
        let mut host = FirmataBoard::new(Vec::new(), pins());
        host.connect().unwrap();
        let mut board = FirmataBoardState::new(pins());
        board.receive(host.link());
        assert!(board.outputs().is_safe(), "{:?}", board.outputs());
        // No prefix of the connect bytes turns a pump on. (A valve wired to vent on a high
        // level is closed at power-on until its pin is set: wire valves to vent unpowered.)
        let bytes = host.link().clone();
        for n in 0..=bytes.len() {
            let mut b = FirmataBoardState::new(pins());
            b.receive(&bytes[..n]);
            assert!(b.outputs().pwm_percent.iter().all(|&u| u == 0.0), "after {n} bytes: {:?}", b.outputs());
        }
    }

    #[test]
    fn firmata_outputs_reach_the_board_and_safe_state_undoes_them() {
        let mut host = FirmataBoard::new(Vec::new(), pins());
        host.connect().unwrap();
        host.apply(&running()).unwrap();
        let mut board = FirmataBoardState::new(pins());
        board.receive(host.link());
        let out = board.outputs();
        assert_eq!(out.vented, [false, false]);
        assert!((out.pwm_percent[0] - 60.0).abs() < 0.2 && (out.pwm_percent[1] - 35.5).abs() < 0.2, "{out:?}");
        host.safe_state().unwrap();
        let mut board = FirmataBoardState::new(pins());
        board.receive(host.link());
        assert!(board.outputs().is_safe());
    }

    #[test]
    fn firmata_board_answers_a_version_query() {
        let mut board = FirmataBoardState::new(pins());
        let reply = board.receive(&Message::Version { major: 0, minor: 0 }.to_bytes());
        assert_eq!(firmata::Parser::new().messages(&reply), [Message::Version { major: 2, minor: 5 }]);
    }

    #[test]
    fn line_board_follows_the_host_and_acks_heartbeats() {
        let mut host = LineBoard::new(Vec::new(), Duration::from_millis(100));
        host.connect().unwrap();
        host.apply(&running()).unwrap();
        let mut board = LineBoardState::new(2, 2);
        let replies = board.receive(host.link(), Duration::from_millis(10));
        assert_eq!(board.outputs(), &running());
        assert!(replies.contains("ACK 1*"), "{replies}");
        assert_eq!(board.rejected, 0);
    }

    #[test]
    fn line_board_vents_by_itself_when_the_host_goes_quiet() {
        let mut host = LineBoard::new(Vec::new(), Duration::from_millis(100));
        host.connect().unwrap();
        host.apply(&running()).unwrap();
        let mut board = LineBoardState::new(2, 2);
        board.receive(host.link(), Duration::from_millis(0));
        assert_eq!(board.tick(Duration::from_millis(90)), None);
        assert!(!board.outputs().is_safe());
        let msg = board.tick(Duration::from_millis(101)).expect("watchdog fires");
        assert_eq!(BoardLine::parse(&msg), Ok(BoardLine::Vented { reason: "watchdog".into() }));
        assert!(board.outputs().is_safe());
        assert_eq!(board.watchdog_trips, 1);
    }

    #[test]
    fn line_board_ignores_corrupted_lines() {
        let mut board = LineBoardState::new(2, 2);
        let mut line = HostLine::Pwm { pump: 0, percent: 80.0 }.encode().into_bytes();
        line[5] ^= 0x01;
        board.receive(&line, Duration::ZERO);
        assert!(board.outputs().is_safe());
        assert_eq!(board.rejected, 1);
    }
}
