//! The pneumatic board: pumps driven by PWM, valves that hold pressure or vent. One trait,
//! two protocols: Firmata (any board running StandardFirmata) and the softtrack line protocol
//! (custom firmware with a heartbeat watchdog). Each host driver writes to any `Write`; the
//! board side of each protocol is here too, as a plain state machine, so the emulator and
//! the tests can check what a real board would have done with the bytes.

use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use crate::firmata::{self, Capabilities, Message, PinMode};
use crate::line::{self, BoardLine, HostLine};

/// A board's serial link: bytes both ways, and how many are waiting, so that the loop can
/// take a board's replies without ever blocking on a read.
pub trait BoardLink: Read + Write {
    fn waiting(&mut self) -> std::io::Result<usize>;
}

impl BoardLink for serialport::TTYPort {
    fn waiting(&mut self) -> std::io::Result<usize> {
        Ok(serialport::SerialPort::bytes_to_read(self).map_err(std::io::Error::other)? as usize)
    }
}

/// How long to wait for a board to answer after its port opens. An Uno or Mega resets when
/// its port opens (DTR): its bootloader takes 1 to 2 s, then StandardFirmata blinks its
/// version before it reports it; 5 s covers both with room.
pub const DEFAULT_HANDSHAKE: Duration = Duration::from_secs(5);

/// How often a query is sent again while the board does not answer: bytes that reach a
/// booting board are swallowed by its bootloader.
const ASK_AGAIN: Duration = Duration::from_millis(250);

/// Read what has arrived within the link's own read timeout: an empty Vec if nothing did.
fn read_some(link: &mut impl Read) -> std::io::Result<Vec<u8>> {
    let mut buf = [0u8; 256];
    match link.read(&mut buf) {
        Ok(0) => Err(std::io::Error::new(ErrorKind::UnexpectedEof, "the port closed")),
        Ok(n) => Ok(buf[..n].to_vec()),
        Err(e) if crate::nothing_yet(&e) => Ok(Vec::new()),
        Err(e) => Err(e),
    }
}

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
    /// Take what the board has said since, without waiting: its newest analog readings, and
    /// any sign that it has stopped, vented or restarted (an error, as from `apply`).
    fn poll(&mut self) -> std::io::Result<()> {
        Ok(())
    }
    /// The newest raw reading of each analog channel of board `board` (0 for a single
    /// board), as of the last `poll` or `apply`; empty if it has sent none.
    fn adc(&self, board: usize) -> &[u16] {
        let _ = board;
        &[]
    }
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
    fn poll(&mut self) -> std::io::Result<()> {
        (**self).poll()
    }
    fn adc(&self, board: usize) -> &[u16] {
        (**self).adc(board)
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

    fn poll(&mut self) -> std::io::Result<()> {
        self.each(|b, _, _| b.poll())
    }

    fn adc(&self, board: usize) -> &[u16] {
        self.boards.get(board).map_or(&[], |(b, _, _)| b.adc(0))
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

/// What a Firmata board said of itself in the handshake.
#[derive(Clone, Debug, PartialEq)]
pub struct FirmataIdentity {
    /// The Firmata protocol version (REPORT_VERSION).
    pub protocol: (u8, u8),
    /// The firmware's name and version, if it reported them ("StandardFirmata.ino", 2.5).
    pub firmware: Option<(String, u8, u8)>,
    pub capabilities: Capabilities,
}

impl std::fmt::Display for FirmataIdentity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.firmware {
            Some((name, major, minor)) => write!(f, "{name} {major}.{minor}")?,
            None => write!(f, "unnamed firmware")?,
        }
        write!(f, ", Firmata protocol {}.{}", self.protocol.0, self.protocol.1)
    }
}

/// The host side of a board running StandardFirmata.
pub struct FirmataBoard<L: Read + Write> {
    link: L,
    pins: PinMap,
    buf: Vec<u8>,
    /// The port, for messages.
    port: String,
    handshake: Duration,
    identity: Option<FirmataIdentity>,
}

impl<L: Read + Write> FirmataBoard<L> {
    pub fn new(link: L, pins: PinMap) -> Self {
        FirmataBoard {
            link,
            pins,
            buf: Vec::with_capacity(64),
            port: "board".into(),
            handshake: DEFAULT_HANDSHAKE,
            identity: None,
        }
    }

    /// Name the port in messages, and wait up to `handshake` for the board to answer.
    pub fn on_port(mut self, port: &str, handshake: Duration) -> Self {
        self.port = port.to_string();
        self.handshake = handshake;
        self
    }

    pub fn link(&self) -> &L {
        &self.link
    }

    /// What the board said of itself, once connected.
    pub fn identity(&self) -> Option<&FirmataIdentity> {
        self.identity.as_ref()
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

    /// Ask the board who it is and what its pins can do, until it answers or `handshake`
    /// has passed. A board that resets as its port opens swallows what it hears while it
    /// boots, then reports its version by itself; the queries are repeated meanwhile.
    pub fn identify(&mut self) -> std::io::Result<FirmataIdentity> {
        let begin = Instant::now();
        let mut parser = firmata::Parser::new();
        let (mut protocol, mut firmware, mut capabilities) = (None, None, None::<(Capabilities, Instant)>);
        let (mut asked, mut capabilities_asked) = (None::<Instant>, false);
        let mut heard_anything = false;
        while begin.elapsed() < self.handshake {
            let due = asked.is_none_or(|at| at.elapsed() >= ASK_AGAIN);
            if due || (protocol.is_some() && !capabilities_asked) {
                let mut q = Vec::new();
                if due {
                    Message::Version { major: 0, minor: 0 }.encode(&mut q);
                    Message::Firmware { major: 0, minor: 0, name: String::new() }.encode(&mut q);
                }
                if protocol.is_some() && capabilities.is_none() {
                    Message::Sysex { command: firmata::CAPABILITY_QUERY, data: Vec::new() }.encode(&mut q);
                    capabilities_asked = true;
                }
                self.link.write_all(&q)?;
                self.link.flush()?;
                if due {
                    asked = Some(Instant::now());
                }
            }
            let bytes = read_some(&mut self.link)?;
            heard_anything |= !bytes.is_empty();
            parser.push(&bytes, |m| match m {
                Message::Version { major, minor } => protocol = Some((major, minor)),
                Message::Firmware { major, minor, name } if !name.is_empty() => firmware = Some((name, major, minor)),
                Message::Sysex { command: firmata::CAPABILITY_RESPONSE, data } => {
                    capabilities = Capabilities::parse(&data).map(|c| (c, Instant::now()))
                }
                _ => {}
            });
            // Firmware that does not report its name is given a little longer to do so.
            if let (Some(p), Some((c, at))) = (protocol, &capabilities) {
                if firmware.is_some() || at.elapsed() >= 2 * ASK_AGAIN {
                    return Ok(FirmataIdentity { protocol: p, firmware, capabilities: c.clone() });
                }
            }
        }
        let waited = self.handshake.as_secs_f64();
        let port = &self.port;
        Err(std::io::Error::other(match (protocol, heard_anything) {
            (None, false) => format!(
                "{port}: no answer in {waited:.1} s; expected StandardFirmata (Firmata protocol 2.x) to report \
                 its version. Is StandardFirmata flashed on the board, is this its port, and is board.baud \
                 (57600 for StandardFirmata) the sketch's?"
            ),
            (None, true) => format!(
                "{port}: the board sent bytes but no Firmata version report in {waited:.1} s; expected \
                 StandardFirmata (Firmata protocol 2.x). Is board.baud the sketch's (57600 for StandardFirmata), \
                 and is it Firmata (protocol = \"line\" is for the line-protocol firmware)?"
            ),
            (Some((major, minor)), _) => format!(
                "{port}: the board reports Firmata protocol {major}.{minor} but did not answer the capability \
                 query in {waited:.1} s; expected StandardFirmata (Firmata protocol 2.x)"
            ),
        }))
    }

    /// Every pump pin must do PWM and every valve pin be a digital output.
    fn check_pins(&self, caps: &Capabilities) -> std::io::Result<()> {
        let port = &self.port;
        for &pin in &self.pins.pumps {
            if !caps.supports(pin, PinMode::Pwm) {
                let pwm = caps.pins_with(PinMode::Pwm).iter().map(u8::to_string).collect::<Vec<_>>().join(", ");
                return Err(std::io::Error::other(format!(
                    "{port}: pump pin {pin} cannot do PWM: {}; this board does PWM on pins {pwm}",
                    caps.describe(pin)
                )));
            }
        }
        for v in &self.pins.valves {
            if !caps.supports(v.pin, PinMode::Output) {
                return Err(std::io::Error::other(format!(
                    "{port}: valve pin {} cannot be a digital output: {}",
                    v.pin,
                    caps.describe(v.pin)
                )));
            }
        }
        Ok(())
    }
}

impl<L: Read + Write> Board for FirmataBoard<L> {
    fn connect(&mut self) -> std::io::Result<()> {
        // Before any pin is set: the board must be StandardFirmata, speaking protocol 2.x, with
        // pins that can do what they are given. A board that ignored us would leave the
        // host believing it drives pumps that never move.
        let identity = self.identify()?;
        if identity.protocol.0 != 2 {
            return Err(std::io::Error::other(format!(
                "{}: the board speaks Firmata protocol {}.{}; expected 2.x (StandardFirmata 2.5 or later)",
                self.port, identity.protocol.0, identity.protocol.1
            )));
        }
        self.check_pins(&identity.capabilities)?;
        self.identity = Some(identity);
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
pub struct LineBoard<L: BoardLink> {
    link: L,
    watchdog: Duration,
    seq: u32,
    buf: String,
    port: String,
    handshake: Duration,
    /// The pumps, valves and analog channels the config uses; the board's HELLO must have at
    /// least these.
    drives: (usize, usize, usize),
    splitter: line::LineSplitter,
    /// What the board said in its HELLO: version, pumps, valves, analog channels.
    hello: Option<(u32, u8, u8, u8)>,
    /// The board's newest analog readings, one per channel of its HELLO, from the `ADC`
    /// line that follows each ACK; empty until the first.
    adc: Vec<u16>,
    /// Heartbeats sent and not yet acknowledged, oldest first, with when they were sent.
    unacked: std::collections::VecDeque<(u32, Instant)>,
    /// When the last SAFE went out: the board answers it with HELLO.
    last_safe: Option<Instant>,
}

/// How long after a SAFE its HELLO may come: a HELLO later than that is a board that
/// restarted by itself.
const HELLO_AFTER_SAFE: Duration = Duration::from_secs(1);

impl<L: BoardLink> LineBoard<L> {
    /// A board driving `pumps` pumps and `valves` valves, venting after `watchdog` without a
    /// valid line.
    pub fn new(link: L, watchdog: Duration, pumps: usize, valves: usize) -> Self {
        LineBoard {
            link,
            watchdog,
            seq: 0,
            buf: String::new(),
            port: "board".into(),
            handshake: DEFAULT_HANDSHAKE,
            drives: (pumps, valves, 0),
            splitter: line::LineSplitter::default(),
            hello: None,
            adc: Vec::new(),
            unacked: std::collections::VecDeque::new(),
            last_safe: None,
        }
    }

    /// Read the first `channels` analog channels: the board must have them.
    pub fn reading(mut self, channels: usize) -> Self {
        self.drives.2 = channels;
        self
    }

    /// Name the port in messages, and wait up to `handshake` for the board's HELLO.
    pub fn on_port(mut self, port: &str, handshake: Duration) -> Self {
        self.port = port.to_string();
        self.handshake = handshake;
        self
    }

    pub fn link(&self) -> &L {
        &self.link
    }

    #[cfg(test)]
    fn link_mut(&mut self) -> &mut L {
        &mut self.link
    }

    /// The board's HELLO: protocol version, pumps, valves, analog channels.
    pub fn hello(&self) -> Option<(u32, u8, u8, u8)> {
        self.hello
    }

    /// The newest raw reading of each analog channel (0 to 1023), as of the last reply read;
    /// empty before the first `ADC` line.
    pub fn adc(&self) -> &[u16] {
        &self.adc
    }

    /// How long the board may leave a heartbeat unanswered before it counts as gone: its
    /// own watchdog time, after which it has vented by itself anyway.
    pub fn ack_limit(&self) -> Duration {
        self.watchdog
    }

    fn err(&self, what: String) -> std::io::Error {
        std::io::Error::other(format!("{}: {what}", self.port))
    }

    /// Take every line the board has sent, without blocking.
    fn take_replies(&mut self) -> std::io::Result<Vec<Result<BoardLine, line::LineError>>> {
        let mut lines = Vec::new();
        while self.link.waiting()? > 0 {
            let bytes = read_some(&mut self.link)?;
            if bytes.is_empty() {
                break;
            }
            self.splitter.push(&bytes, |l| lines.push(BoardLine::parse(l)));
        }
        Ok(lines)
    }

    /// Act on the board's replies: ACKs settle heartbeats; a VENTED, an ERR or a HELLO no
    /// SAFE asked for is the board acting on its own, which ends the trial.
    fn check_replies(&mut self) -> std::io::Result<()> {
        for reply in self.take_replies()? {
            match reply {
                Ok(BoardLine::Ack { seq }) => {
                    while self.unacked.front().is_some_and(|&(s, _)| s.wrapping_sub(seq) as i32 <= 0) {
                        self.unacked.pop_front();
                    }
                }
                Ok(BoardLine::Adc { values }) => {
                    let channels = self.hello.map_or(0, |h| usize::from(h.3));
                    if values.len() != channels {
                        return Err(self.err(format!(
                            "the board sent {} analog readings, but its HELLO says it has {channels} channels",
                            values.len()
                        )));
                    }
                    self.adc = values;
                }
                Ok(BoardLine::Hello { .. }) if self.last_safe.is_some_and(|at| at.elapsed() < HELLO_AFTER_SAFE) => {}
                Ok(BoardLine::Hello { .. }) => {
                    return Err(self.err("the board restarted (it sent HELLO unasked) and is vented".into()));
                }
                Ok(BoardLine::Vented { reason }) => {
                    return Err(self.err(format!("the board vented by itself: {reason}")));
                }
                Ok(BoardLine::Error { text }) => return Err(self.err(format!("the board refused a line: {text}"))),
                // A damaged reply is ignored, as the board ignores a damaged line.
                Err(_) => {}
            }
        }
        if let Some(&(seq, sent)) = self.unacked.front()
            && sent.elapsed() > self.ack_limit()
        {
            return Err(self.err(format!(
                "the board stopped answering: heartbeat {seq} not acknowledged after {} ms (the limit is \
                 board.watchdog_ms, {} ms); check its cable and power",
                sent.elapsed().as_millis(),
                self.ack_limit().as_millis()
            )));
        }
        Ok(())
    }
}

impl<L: BoardLink> Board for LineBoard<L> {
    fn connect(&mut self) -> std::io::Result<()> {
        // SAFE first, and again while the board boots (it swallows what it hears then); it
        // answers each SAFE with its HELLO.
        let begin = Instant::now();
        let mut asked: Option<Instant> = None;
        let mut heard = false;
        while self.hello.is_none() && begin.elapsed() < self.handshake {
            if asked.is_none_or(|at| at.elapsed() >= ASK_AGAIN) {
                self.safe_state()?;
                asked = Some(Instant::now());
            }
            let bytes = read_some(&mut self.link)?;
            heard |= !bytes.is_empty();
            let mut hello = None;
            self.splitter.push(&bytes, |l| {
                if let Ok(BoardLine::Hello { version, pumps, valves, adc }) = BoardLine::parse(l) {
                    hello = Some((version, pumps, valves, adc));
                }
            });
            self.hello = hello.or(self.hello);
        }
        let Some((version, pumps, valves, adc)) = self.hello else {
            let waited = self.handshake.as_secs_f64();
            return Err(self.err(if heard {
                format!(
                    "the board sent bytes but no HELLO in {waited:.1} s; expected line-protocol firmware \
                     (HELLO softtrack-line {}). Is board.baud the firmware's, and is it not StandardFirmata \
                     (protocol = \"firmata\")?",
                    line::VERSION
                )
            } else {
                format!(
                    "no answer in {waited:.1} s; expected line-protocol firmware to answer SAFE with HELLO \
                     softtrack-line {}. Is the firmware flashed, is this its port, and is board.baud the firmware's?",
                    line::VERSION
                )
            }));
        };
        if !(line::OLDEST_VERSION..=line::VERSION).contains(&version) {
            return Err(self.err(format!(
                "the board speaks line protocol version {version}; expected {} to {}",
                line::OLDEST_VERSION,
                line::VERSION
            )));
        }
        let (want_pumps, want_valves, want_adc) = self.drives;
        if usize::from(pumps) < want_pumps || usize::from(valves) < want_valves {
            return Err(self.err(format!(
                "the board has {pumps} pump(s) and {valves} valve(s) (its HELLO), but board.pumps and \
                 board.valves give it {want_pumps} and {want_valves}"
            )));
        }
        if usize::from(adc) < want_adc {
            return Err(self.err(format!(
                "the board has {adc} analog channel(s) (its HELLO, protocol version {version}), but a joint's \
                 angle reads channel {}",
                want_adc - 1
            )));
        }
        let ms = u32::try_from(self.watchdog.as_millis()).unwrap_or(u32::MAX).clamp(20, 5000);
        self.link.write_all(HostLine::Watchdog { ms }.encode().as_bytes())?;
        self.link.flush()
    }

    fn apply(&mut self, outputs: &Outputs) -> std::io::Result<()> {
        self.check_replies()?;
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
        self.link.flush()?;
        // Bounded: a board that never answers fails the check long before this fills.
        if self.unacked.len() == 4096 {
            self.unacked.pop_front();
        }
        self.unacked.push_back((self.seq, Instant::now()));
        Ok(())
    }

    fn poll(&mut self) -> std::io::Result<()> {
        self.check_replies()
    }

    fn adc(&self, _board: usize) -> &[u16] {
        &self.adc
    }

    fn safe_state(&mut self) -> std::io::Result<()> {
        self.link.write_all(HostLine::Safe.encode().as_bytes())?;
        self.link.flush()?;
        self.last_safe = Some(Instant::now());
        // After SAFE no heartbeat is owed an answer: the board is vented whatever it says.
        self.unacked.clear();
        Ok(())
    }
}

/// The pins of an Arduino Uno as StandardFirmata 2.5 reports them in its CAPABILITY_RESPONSE:
/// 0 and 1 carry the serial link and offer nothing; 2 to 19 are digital (INPUT, OUTPUT,
/// PULLUP, SERVO), with PWM on 3, 5, 6, 9, 10 and 11; 14 to 19 (A0 to A5) are also ANALOG,
/// and 18 and 19 (A4, A5) also I2C.
pub fn uno_capabilities() -> Capabilities {
    let pins = (0u8..20)
        .map(|pin| {
            let mut modes = Vec::new();
            if pin >= 2 {
                modes.extend([(PinMode::Input as u8, 1), (PinMode::Pullup as u8, 1), (PinMode::Output as u8, 1)]);
            }
            if pin >= 14 {
                modes.push((PinMode::Analog as u8, 10));
            }
            if [3, 5, 6, 9, 10, 11].contains(&pin) {
                modes.push((PinMode::Pwm as u8, 8));
            }
            if pin >= 2 {
                modes.push((PinMode::Servo as u8, 14));
            }
            if pin == 18 || pin == 19 {
                modes.push((PinMode::I2c as u8, 1));
            }
            modes
        })
        .collect();
    Capabilities { pins }
}

/// How long an Uno's bootloader holds the serial line after a reset (DTR, as its port opens)
/// before the sketch starts: bytes that arrive meanwhile are lost.
pub const UNO_BOOT: Duration = Duration::from_millis(1600);

/// What runs on an emulated board: bytes from the host in, at board time `now`, replies
/// out. Called every period, with no bytes too, so that the board can act on its own time.
pub trait Firmware {
    fn hear(&mut self, bytes: &[u8], now: Duration) -> Vec<u8>;
    /// The host opened the port: a board with auto-reset restarts.
    fn port_opened(&mut self, now: Duration);
    /// The outputs as the hardware drives them.
    fn outputs(&self) -> Outputs;
    /// In its bootloader, hearing nothing.
    fn booting(&self) -> bool;
}

/// Where a board is in its power cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Power {
    /// In the bootloader until then: everything heard is lost.
    Booting { until: Duration },
    /// The sketch runs; `greeted` once it has said what it says at start.
    Running { greeted: bool },
}

/// A board running StandardFirmata, as the emulator plays it: an Uno by default, with the
/// auto-reset of its port and StandardFirmata's rules for pin modes (a pin starts as a
/// digital OUTPUT or ANALOG input, not PWM; an analog write to a pin not in PWM mode and a
/// digital write to a pin not in OUTPUT mode are ignored; a PWM mode for a pin without PWM
/// is ignored).
#[derive(Clone, Debug)]
pub struct FirmataBoardState {
    parser: firmata::Parser,
    pins: PinMap,
    capabilities: Capabilities,
    modes: Vec<Option<u8>>,
    analog: Vec<u16>,
    digital: Vec<bool>,
    /// Bootloader time after each port open; zero for a board without auto-reset.
    pub boot: Duration,
    power: Power,
    /// No firmware answers: the board hears nothing and says nothing.
    pub silent: bool,
    /// Resets so far (port opens with auto-reset).
    pub resets: u32,
}

impl FirmataBoardState {
    /// An Uno with StandardFirmata running (it was powered before the host came), resetting
    /// for [`UNO_BOOT`] whenever its port opens.
    pub fn new(pins: PinMap) -> Self {
        let capabilities = uno_capabilities();
        let n = capabilities.pins.len();
        let mut board = FirmataBoardState {
            parser: firmata::Parser::new(),
            pins,
            capabilities,
            modes: vec![None; n],
            analog: vec![0; n],
            digital: vec![false; n],
            boot: UNO_BOOT,
            power: Power::Running { greeted: true },
            silent: false,
            resets: 0,
        };
        board.system_reset();
        board
    }

    /// A board that does not reset when its port opens (or whose reset is disabled).
    pub fn without_reset(mut self) -> Self {
        self.boot = Duration::ZERO;
        self
    }

    /// Whether the sketch runs (not in the bootloader).
    pub fn running(&self) -> bool {
        matches!(self.power, Power::Running { .. })
    }

    /// What StandardFirmata says as it starts: its protocol version, then its name and
    /// version.
    pub fn greeting() -> Vec<u8> {
        let mut v = Message::Version { major: 2, minor: 5 }.to_bytes();
        Message::Firmware { major: 2, minor: 5, name: "StandardFirmata.ino".into() }.encode(&mut v);
        v
    }

    /// StandardFirmata's systemResetCallback: analog-capable pins to ANALOG, the others to
    /// OUTPUT, all low.
    fn system_reset(&mut self) {
        for pin in 0..self.capabilities.pins.len() {
            let p = pin as u8;
            self.modes[pin] = if self.capabilities.supports(p, PinMode::Analog) {
                Some(PinMode::Analog as u8)
            } else if self.capabilities.supports(p, PinMode::Output) {
                Some(PinMode::Output as u8)
            } else {
                None
            };
            self.analog[pin] = 0;
            self.digital[pin] = false;
        }
    }

    fn set_mode(&mut self, pin: usize, mode: u8, replies: &mut Vec<u8>) {
        let p = pin as u8;
        let supports = |m: PinMode| self.capabilities.supports(p, m);
        let known = [
            PinMode::Input,
            PinMode::Output,
            PinMode::Analog,
            PinMode::Pwm,
            PinMode::Servo,
            PinMode::I2c,
            PinMode::Pullup,
        ];
        match known.iter().find(|m| **m as u8 == mode) {
            Some(&m) if supports(m) => {
                self.modes[pin] = Some(mode);
                self.analog[pin] = 0;
                self.digital[pin] = false;
            }
            // A mode the pin cannot take is ignored, as StandardFirmata does, without a word.
            Some(_) => {}
            None => replies.extend(
                Message::Sysex { command: firmata::STRING_DATA, data: string_data("Unknown pin mode") }.to_bytes(),
            ),
        }
    }
}

/// A STRING_DATA payload: each character as two 7-bit bytes.
fn string_data(text: &str) -> Vec<u8> {
    text.bytes().flat_map(|b| [b & 0x7F, b >> 7]).collect()
}

impl Firmware for FirmataBoardState {
    fn port_opened(&mut self, now: Duration) {
        if !self.boot.is_zero() {
            self.power = Power::Booting { until: now + self.boot };
            self.resets += 1;
            // In reset every pin is an input: the outputs float (off) until the sketch sets them.
            self.modes.iter_mut().for_each(|m| *m = None);
        }
    }

    fn hear(&mut self, bytes: &[u8], now: Duration) -> Vec<u8> {
        let mut replies = Vec::new();
        if self.silent {
            return replies;
        }
        match self.power {
            Power::Booting { until } if now < until => return replies,
            Power::Booting { .. } => self.power = Power::Running { greeted: false },
            Power::Running { .. } => {}
        }
        if self.power == (Power::Running { greeted: false }) {
            // setup(): Firmata.begin reports the version and firmware, then the pins reset.
            replies.extend(Self::greeting());
            self.system_reset();
            self.power = Power::Running { greeted: true };
            // The bootloader lost what came before; what comes now is heard.
        }
        let mut messages = Vec::new();
        self.parser.push(bytes, |m| messages.push(m));
        let n = self.modes.len();
        for m in messages {
            match m {
                Message::SetPinMode { pin, mode } if usize::from(pin) < n => {
                    self.set_mode(usize::from(pin), mode, &mut replies)
                }
                Message::Analog { pin, value } if usize::from(pin) < n => {
                    if self.modes[usize::from(pin)] == Some(PinMode::Pwm as u8) {
                        self.analog[usize::from(pin)] = value;
                    }
                }
                Message::SetDigitalPin { pin, high } if usize::from(pin) < n => {
                    if self.modes[usize::from(pin)] == Some(PinMode::Output as u8) {
                        self.digital[usize::from(pin)] = high;
                    }
                }
                Message::DigitalPort { port, mask } => {
                    for i in 0..8 {
                        let pin = usize::from(port) * 8 + i;
                        let writable = [Some(PinMode::Output as u8), Some(PinMode::Input as u8)];
                        if pin < n && writable.contains(&self.modes[pin]) {
                            self.digital[pin] = mask & (1 << i) != 0;
                        }
                    }
                }
                Message::Version { .. } => Message::Version { major: 2, minor: 5 }.encode(&mut replies),
                Message::Firmware { .. } => replies.extend(Self::greeting().into_iter().skip(3)),
                Message::Sysex { command: firmata::CAPABILITY_QUERY, .. } => {
                    self.capabilities.message().encode(&mut replies)
                }
                Message::SystemReset => self.system_reset(),
                _ => {}
            }
        }
        replies
    }

    /// A pump whose pin is in PWM mode runs at its duty; one in OUTPUT mode, driven high,
    /// at full power; otherwise it is off. A valve whose pin is not a driven output is at its
    /// power-on level, low.
    fn outputs(&self) -> Outputs {
        let mode = |p: u8| self.modes.get(usize::from(p)).copied().flatten();
        let high = |p: u8| self.digital.get(usize::from(p)).copied().unwrap_or(false);
        Outputs {
            pwm_percent: self
                .pins
                .pumps
                .iter()
                .map(|&p| match mode(p) {
                    Some(m) if m == PinMode::Pwm as u8 => {
                        f64::from(self.analog[usize::from(p)].min(255)) / 255.0 * 100.0
                    }
                    Some(m) if m == PinMode::Output as u8 && high(p) => 100.0,
                    _ => 0.0,
                })
                .collect(),
            vented: self
                .pins
                .valves
                .iter()
                .map(|v| {
                    let level = mode(v.pin) == Some(PinMode::Output as u8) && high(v.pin);
                    level == v.vent_high
                })
                .collect(),
        }
    }

    fn booting(&self) -> bool {
        !self.running()
    }
}

/// A board with line-protocol firmware, as the emulator plays it, watchdog included, on an
/// Uno that resets as its port opens.
#[derive(Clone, Debug)]
pub struct LineBoardState {
    splitter: line::LineSplitter,
    outputs: Outputs,
    watchdog: Duration,
    last_heard: Duration,
    /// Bootloader time after each port open; zero for a board without auto-reset.
    pub boot: Duration,
    power: Power,
    /// From then on the board says nothing (no ACK, no HELLO), though it still acts on
    /// what it hears: a reply path that broke.
    pub mute_from: Option<Duration>,
    /// Times the watchdog vented the board by itself.
    pub watchdog_trips: u64,
    /// Lines refused for their checksum or form.
    pub rejected: u64,
    /// What its analog channels read (0 to 1023), one per channel, sent after each ACK;
    /// set by whoever plays the sensors.
    pub adc: Vec<u16>,
}

impl LineBoardState {
    pub fn new(pumps: usize, valves: usize) -> Self {
        LineBoardState {
            splitter: line::LineSplitter::default(),
            outputs: Outputs::safe(pumps, valves),
            watchdog: Duration::from_millis(200),
            last_heard: Duration::ZERO,
            boot: UNO_BOOT,
            power: Power::Running { greeted: true },
            mute_from: None,
            watchdog_trips: 0,
            rejected: 0,
            adc: Vec::new(),
        }
    }

    /// A board with `channels` analog inputs, each reading 0 until set.
    pub fn with_adc(mut self, channels: usize) -> Self {
        self.adc = vec![0; channels];
        self
    }

    /// A board that does not reset when its port opens.
    pub fn without_reset(mut self) -> Self {
        self.boot = Duration::ZERO;
        self
    }

    pub fn greeting(&self) -> String {
        BoardLine::Hello {
            version: line::VERSION,
            pumps: self.outputs.pwm_percent.len() as u8,
            valves: self.outputs.vented.len() as u8,
            adc: self.adc.len() as u8,
        }
        .encode()
    }

    /// Take bytes from the host at board time `now`; returns the board's replies.
    pub fn receive(&mut self, bytes: &[u8], now: Duration) -> String {
        let mut replies = String::new();
        match self.power {
            Power::Booting { until } if now < until => return replies,
            Power::Booting { .. } | Power::Running { greeted: false } => {
                // Power-up: vented from the first instruction, then HELLO.
                self.go_safe();
                self.watchdog = Duration::from_millis(200);
                self.last_heard = now;
                replies += &self.greeting();
                self.power = Power::Running { greeted: true };
            }
            Power::Running { greeted: true } => {}
        }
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
                HostLine::Heartbeat { seq } => {
                    replies += &BoardLine::Ack { seq }.encode();
                    if !self.adc.is_empty() {
                        replies += &BoardLine::Adc { values: self.adc.clone() }.encode();
                    }
                }
                HostLine::Watchdog { ms } => self.watchdog = Duration::from_millis(u64::from(ms)),
            }
        }
        if self.mute_from.is_some_and(|m| now >= m) {
            replies.clear();
        }
        replies
    }

    /// Advance board time: past the watchdog with no valid line, vent by itself.
    pub fn tick(&mut self, now: Duration) -> Option<String> {
        if self.running() && now.saturating_sub(self.last_heard) > self.watchdog && !self.outputs.is_safe() {
            self.go_safe();
            self.watchdog_trips += 1;
            let vented = BoardLine::Vented { reason: "watchdog".into() }.encode();
            return (!self.mute_from.is_some_and(|m| now >= m)).then_some(vented);
        }
        None
    }

    fn running(&self) -> bool {
        matches!(self.power, Power::Running { .. })
    }

    fn go_safe(&mut self) {
        self.outputs = Outputs::safe(self.outputs.pwm_percent.len(), self.outputs.vented.len());
    }

    pub fn outputs(&self) -> &Outputs {
        &self.outputs
    }
}

impl Firmware for LineBoardState {
    fn port_opened(&mut self, now: Duration) {
        if !self.boot.is_zero() {
            self.power = Power::Booting { until: now + self.boot };
            // In reset every output is off: the firmware boots vented.
            self.go_safe();
        }
    }

    fn hear(&mut self, bytes: &[u8], now: Duration) -> Vec<u8> {
        let mut replies = self.receive(bytes, now).into_bytes();
        if let Some(msg) = self.tick(now) {
            replies.extend(msg.into_bytes());
        }
        replies
    }

    fn outputs(&self) -> Outputs {
        self.outputs.clone()
    }

    fn booting(&self) -> bool {
        !self.running()
    }
}

/// An emulated board behind an in-memory link, on the wall clock: what the host writes
/// reaches the firmware at once, and its replies wait to be read. For tests of the host
/// drivers without pseudo-terminals.
pub struct Attached<F: Firmware> {
    pub firmware: F,
    start: Instant,
    replies: std::collections::VecDeque<u8>,
    /// Every byte the host wrote.
    pub written: Vec<u8>,
}

impl<F: Firmware> Attached<F> {
    /// `firmware` with its port just opened.
    pub fn open(mut firmware: F) -> Self {
        firmware.port_opened(Duration::ZERO);
        Attached { firmware, start: Instant::now(), replies: Default::default(), written: Vec::new() }
    }

    fn run(&mut self, bytes: &[u8]) {
        let replies = self.firmware.hear(bytes, self.start.elapsed());
        self.replies.extend(replies);
    }
}

impl<F: Firmware> Write for Attached<F> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.written.extend_from_slice(buf);
        self.run(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<F: Firmware> Read for Attached<F> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.replies.is_empty() {
            // Board time moves on while the host waits, as on a serial port's timeout.
            std::thread::sleep(Duration::from_millis(1));
            self.run(&[]);
        }
        if self.replies.is_empty() {
            return Err(std::io::Error::new(ErrorKind::TimedOut, "nothing yet"));
        }
        let n = buf.len().min(self.replies.len());
        for (slot, b) in buf.iter_mut().zip(self.replies.drain(..n)) {
            *slot = b;
        }
        Ok(n)
    }
}

impl<F: Firmware> BoardLink for Attached<F> {
    fn waiting(&mut self) -> std::io::Result<usize> {
        self.run(&[]);
        Ok(self.replies.len())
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

    fn uno(pins: PinMap) -> Attached<FirmataBoardState> {
        Attached::open(FirmataBoardState::new(pins).without_reset())
    }

    fn connected(pins: PinMap) -> FirmataBoard<Attached<FirmataBoardState>> {
        let mut host = FirmataBoard::new(uno(pins.clone()), pins).on_port("/dev/ttyACM0", Duration::from_secs(2));
        host.connect().unwrap();
        host
    }

    #[test]
    fn firmata_connect_is_safe_before_anything_else() {
        let host = connected(pins());
        assert!(host.link().firmware.outputs().is_safe(), "{:?}", host.link().firmware.outputs());
        // No prefix of the connect bytes turns a pump on. (A valve wired to vent on a high
        // level is closed at power-on until its pin is set: wire valves to vent unpowered.)
        let bytes = host.link().written.clone();
        for n in 0..=bytes.len() {
            let mut b = FirmataBoardState::new(pins()).without_reset();
            b.hear(&bytes[..n], Duration::ZERO);
            assert!(b.outputs().pwm_percent.iter().all(|&u| u == 0.0), "after {n} bytes: {:?}", b.outputs());
        }
        let identity = host.identity().unwrap();
        assert_eq!(identity.to_string(), "StandardFirmata.ino 2.5, Firmata protocol 2.5");
        assert_eq!(identity.capabilities.pins_with(PinMode::Pwm), [3, 5, 6, 9, 10, 11]);
    }

    #[test]
    fn firmata_outputs_reach_the_board_and_safe_state_undoes_them() {
        let mut host = connected(pins());
        host.apply(&running()).unwrap();
        let out = host.link().firmware.outputs();
        assert_eq!(out.vented, [false, false]);
        assert!((out.pwm_percent[0] - 60.0).abs() < 0.2 && (out.pwm_percent[1] - 35.5).abs() < 0.2, "{out:?}");
        host.safe_state().unwrap();
        assert!(host.link().firmware.outputs().is_safe());
    }

    #[test]
    fn firmata_board_answers_a_version_query() {
        let mut board = FirmataBoardState::new(pins()).without_reset();
        let reply = board.hear(&Message::Version { major: 0, minor: 0 }.to_bytes(), Duration::ZERO);
        assert_eq!(firmata::Parser::new().messages(&reply), [Message::Version { major: 2, minor: 5 }]);
    }

    /// StandardFirmata's pins start as digital outputs: an analog write before the pin is
    /// set to PWM is ignored, and so is PWM on a pin that has none.
    #[test]
    fn standard_firmata_ignores_pwm_on_a_pin_not_in_pwm_mode() {
        let mut board = FirmataBoardState::new(pins()).without_reset();
        let mut bytes = Message::Analog { pin: 9, value: 200 }.to_bytes();
        Message::SetPinMode { pin: 8, mode: PinMode::Pwm as u8 }.encode(&mut bytes);
        board.hear(&bytes, Duration::ZERO);
        assert_eq!(board.outputs().pwm_percent, [0.0, 0.0]);
        assert_eq!(board.modes[8], Some(PinMode::Output as u8), "pin 8 has no PWM: its mode stays");
        let mut bytes = Message::SetPinMode { pin: 9, mode: PinMode::Pwm as u8 }.to_bytes();
        Message::Analog { pin: 9, value: 255 }.encode(&mut bytes);
        board.hear(&bytes, Duration::ZERO);
        assert_eq!(board.outputs().pwm_percent, [100.0, 0.0]);
    }

    /// An Uno resets as its port opens: what it hears while its bootloader runs is lost,
    /// then StandardFirmata reports itself. The host waits for that before it sets a pin.
    #[test]
    fn an_uno_that_resets_on_open_is_driven_once_it_has_reported_its_version() {
        let mut board = FirmataBoardState::new(pins());
        board.boot = Duration::from_millis(300);
        // The host that does not wait: every byte lands in the bootloader.
        let mut blind = FirmataBoard::new(Attached::open(board.clone()), pins());
        blind.buf.clear();
        for &pin in &pins().pumps {
            Message::SetPinMode { pin, mode: PinMode::Pwm as u8 }.encode(&mut blind.buf);
        }
        let setup = blind.buf.clone();
        blind.link.write_all(&setup).unwrap();
        blind.apply(&running()).unwrap();
        assert_eq!(blind.link().firmware.outputs().pwm_percent, [0.0, 0.0], "the bootloader swallowed it");
        // The host that does.
        let begin = Instant::now();
        let mut host = FirmataBoard::new(Attached::open(board), pins()).on_port("/dev/ttyACM0", Duration::from_secs(2));
        host.connect().unwrap();
        assert!(begin.elapsed() >= Duration::from_millis(300), "{:?}", begin.elapsed());
        host.apply(&running()).unwrap();
        assert!((host.link().firmware.outputs().pwm_percent[0] - 60.0).abs() < 0.2);
        assert_eq!(host.link().firmware.resets, 1);
    }

    #[test]
    fn a_board_that_answers_nothing_is_named_with_what_was_expected_and_how_long() {
        let mut silent = FirmataBoardState::new(pins()).without_reset();
        silent.silent = true;
        let mut host =
            FirmataBoard::new(Attached::open(silent), pins()).on_port("/dev/ttyACM0", Duration::from_millis(400));
        let e = host.connect().unwrap_err().to_string();
        assert!(
            e.starts_with("/dev/ttyACM0: no answer in 0.4 s; expected StandardFirmata (Firmata protocol 2.x)"),
            "{e}"
        );
        assert!(host.link().written.iter().all(|&b| b != firmata::SET_PIN_MODE), "no pin was set");
    }

    #[test]
    fn a_pump_pin_without_pwm_is_refused_with_the_pins_that_have_it() {
        let mut wrong = pins();
        wrong.pumps = vec![9, 8];
        let mut host = FirmataBoard::new(uno(wrong.clone()), wrong).on_port("/dev/ttyACM0", Duration::from_secs(2));
        let e = host.connect().unwrap_err().to_string();
        assert_eq!(
            e,
            "/dev/ttyACM0: pump pin 8 cannot do PWM: pin 8 supports INPUT, PULLUP, OUTPUT, SERVO; \
             this board does PWM on pins 3, 5, 6, 9, 10, 11"
        );
        assert!(host.link().written.iter().all(|&b| b != firmata::SET_PIN_MODE), "no pin was set");
    }

    fn line_board(pumps: usize, valves: usize) -> LineBoard<Attached<LineBoardState>> {
        LineBoard::new(
            Attached::open(LineBoardState::new(2, 2).without_reset()),
            Duration::from_millis(100),
            pumps,
            valves,
        )
        .on_port("/dev/ttyUSB1", Duration::from_millis(500))
    }

    #[test]
    fn line_board_follows_the_host_and_acks_heartbeats() {
        let mut host = line_board(2, 2);
        host.connect().unwrap();
        assert_eq!(host.hello(), Some((line::VERSION, 2, 2, 0)));
        host.apply(&running()).unwrap();
        assert_eq!(host.link().firmware.outputs(), &running());
        host.apply(&running()).unwrap();
        assert!(host.unacked.len() <= 1, "the first heartbeat was acknowledged: {:?}", host.unacked);
        assert_eq!(host.link().firmware.rejected, 0);
        assert!(host.adc().is_empty(), "a board without channels sends no ADC line");
    }

    /// Each ACK is followed by the readings of every channel, which the host keeps newest.
    #[test]
    fn a_line_board_with_analog_channels_reports_them_after_each_ack() {
        let board = LineBoardState::new(2, 2).without_reset().with_adc(3);
        let mut host = LineBoard::new(Attached::open(board), Duration::from_millis(100), 2, 2)
            .on_port("/dev/ttyUSB1", Duration::from_millis(500));
        host.connect().unwrap();
        assert_eq!(host.hello(), Some((line::VERSION, 2, 2, 3)));
        host.link_mut().firmware.adc = vec![17, 512, 1023];
        host.apply(&running()).unwrap();
        host.apply(&running()).unwrap();
        assert_eq!(host.adc(), [17, 512, 1023]);
        host.link_mut().firmware.adc = vec![18, 511, 0];
        host.apply(&running()).unwrap();
        host.apply(&running()).unwrap();
        assert_eq!(host.adc(), [18, 511, 0]);
        // A reading for a channel the HELLO did not announce is a board out of step.
        host.link_mut().firmware.adc = vec![1, 2, 3, 4];
        host.apply(&running()).unwrap();
        let e = host.apply(&running()).unwrap_err().to_string();
        assert_eq!(e, "/dev/ttyUSB1: the board sent 4 analog readings, but its HELLO says it has 3 channels");
    }

    #[test]
    fn line_board_with_fewer_pumps_than_the_config_is_refused() {
        let mut host = line_board(3, 2);
        let e = host.connect().unwrap_err().to_string();
        assert_eq!(
            e,
            "/dev/ttyUSB1: the board has 2 pump(s) and 2 valve(s) (its HELLO), but board.pumps and board.valves \
             give it 3 and 2"
        );
    }

    /// A board that stops answering: an error within the watchdog time of the first
    /// heartbeat it left unanswered, plus one period of the loop.
    #[test]
    fn a_line_board_that_stops_acking_is_an_error_within_its_watchdog_time() {
        let mut host = line_board(2, 2);
        host.connect().unwrap();
        host.link.firmware.mute_from = Some(Duration::ZERO);
        let period = Duration::from_millis(10);
        let first = Instant::now();
        let e = loop {
            if let Err(e) = host.apply(&running()) {
                break e.to_string();
            }
            std::thread::sleep(period);
            assert!(first.elapsed() < Duration::from_secs(2), "never noticed");
        };
        assert!(first.elapsed() <= host.ack_limit() + 3 * period, "{:?}", first.elapsed());
        assert!(e.starts_with("/dev/ttyUSB1: the board stopped answering: heartbeat 1 not acknowledged"), "{e}");
    }

    #[test]
    fn a_line_board_that_says_nothing_is_named() {
        let mut board = LineBoardState::new(2, 2).without_reset();
        board.mute_from = Some(Duration::ZERO);
        let mut host = LineBoard::new(Attached::open(board), Duration::from_millis(100), 2, 2)
            .on_port("/dev/ttyUSB1", Duration::from_millis(300));
        let e = host.connect().unwrap_err().to_string();
        assert!(e.starts_with("/dev/ttyUSB1: no answer in 0.3 s; expected line-protocol firmware"), "{e}");
    }

    #[test]
    fn line_board_vents_by_itself_when_the_host_goes_quiet() {
        let mut board = LineBoardState::new(2, 2).without_reset();
        let mut bytes = HostLine::Watchdog { ms: 100 }.encode();
        bytes += &HostLine::Pwm { pump: 0, percent: 60.0 }.encode();
        bytes += &HostLine::Valve { valve: 0, vent: false }.encode();
        board.receive(bytes.as_bytes(), Duration::from_millis(0));
        assert_eq!(board.tick(Duration::from_millis(90)), None);
        assert!(!board.outputs().is_safe());
        let msg = board.tick(Duration::from_millis(101)).expect("watchdog fires");
        assert_eq!(BoardLine::parse(&msg), Ok(BoardLine::Vented { reason: "watchdog".into() }));
        assert!(board.outputs().is_safe());
        assert_eq!(board.watchdog_trips, 1);
    }

    #[test]
    fn line_board_ignores_corrupted_lines() {
        let mut board = LineBoardState::new(2, 2).without_reset();
        let mut line = HostLine::Pwm { pump: 0, percent: 80.0 }.encode().into_bytes();
        line[5] ^= 0x01;
        board.receive(&line, Duration::ZERO);
        assert!(board.outputs().is_safe());
        assert_eq!(board.rejected, 1);
    }
}
