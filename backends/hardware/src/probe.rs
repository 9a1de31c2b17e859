//! `softtrack probe`: what is on a serial port, asked without driving anything. A WitMotion
//! sensor streams by itself, so each port is first listened to at the sensor's bauds; a
//! board is then asked who it is: StandardFirmata gets its version, firmware and
//! capability queries (no pin is set), line-protocol firmware gets `SAFE` (its safe state),
//! which it answers with its HELLO.

use std::io::Write;
use std::time::{Duration, Instant};

use crate::board::{FirmataBoard, FirmataIdentity, PinMap};
use crate::detect::{self, Heard};
use crate::firmata::PinMode;
use crate::line::{BoardLine, HostLine, LineSplitter};
use crate::witmotion::{self, register};

/// The bauds a board is asked at: StandardFirmata's, then the other common one.
pub const BOARD_BAUDS: [u32; 2] = [57_600, 115_200];

/// A sensor's own account of its settings, from its registers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Registers {
    /// RSW: bit k sends frame type 0x50 + k.
    pub content: u16,
    pub rate_hz: Option<f64>,
    pub baud: Option<u32>,
}

impl Registers {
    /// The frame types the content register turns on, by name.
    pub fn outputs(&self) -> String {
        let names: Vec<&str> =
            (0..11).filter(|k| self.content & (1 << k) != 0).map(|k| witmotion::frame_name(0x50 + k)).collect();
        if names.is_empty() { "nothing".into() } else { names.join(", ") }
    }
}

/// What was found on a port.
#[derive(Clone, Debug, PartialEq)]
pub enum Found {
    Imu {
        heard: Heard,
        registers: Option<Registers>,
    },
    Firmata {
        baud: u32,
        identity: FirmataIdentity,
    },
    Line {
        baud: u32,
        version: u32,
        pumps: u8,
        valves: u8,
        /// Analog channels (0 for a version 1 board).
        adc: u8,
    },
    /// Nothing known answered; how many bytes came at all.
    Nothing {
        bytes: usize,
    },
}

fn open(port: &str, baud: u32) -> std::io::Result<serialport::TTYPort> {
    serialport::new(port, baud).timeout(Duration::from_millis(5)).open_native().map_err(std::io::Error::other)
}

/// What is on `port`. Opening it may reset a board (an Uno's DTR), which is waited for.
pub fn probe(port: &str) -> std::io::Result<Found> {
    let mut link = open(port, detect::BAUD_ORDER[0])?;
    let mut bytes = 0;
    for baud in detect::BAUD_ORDER {
        serialport::SerialPort::set_baud_rate(&mut link, baud).map_err(std::io::Error::other)?;
        serialport::SerialPort::clear(&link, serialport::ClearBuffer::Input).map_err(std::io::Error::other)?;
        let heard = detect::listen(&mut link, baud, detect::LISTEN_PER_BAUD)?;
        bytes += heard.bytes;
        if heard.valid() {
            // Found: listen longer at this baud for its rate, then ask its registers.
            let heard = detect::listen(&mut link, baud, detect::LISTEN_FOR_RATE)?;
            let registers = read_registers(&mut link)?;
            return Ok(Found::Imu { heard, registers });
        }
    }
    for baud in BOARD_BAUDS {
        serialport::SerialPort::set_baud_rate(&mut link, baud).map_err(std::io::Error::other)?;
        serialport::SerialPort::clear(&link, serialport::ClearBuffer::Input).map_err(std::io::Error::other)?;
        // No pin is set: identify only queries.
        let mut board = FirmataBoard::new(&mut link, PinMap { pumps: vec![], valves: vec![] })
            .on_port(port, Duration::from_millis(2500));
        if let Ok(identity) = board.identify() {
            return Ok(Found::Firmata { baud, identity });
        }
        if let Some((version, pumps, valves, adc)) = line_hello(&mut link)? {
            return Ok(Found::Line { baud, version, pumps, valves, adc });
        }
    }
    Ok(Found::Nothing { bytes })
}

/// Ask a sensor for its content, rate and baud registers (0x02 to 0x05); `None` if it does
/// not answer (older firmware).
fn read_registers(link: &mut serialport::TTYPort) -> std::io::Result<Option<Registers>> {
    link.write_all(&witmotion::read_command(register::CONTENT))?;
    let begin = Instant::now();
    let mut parser = witmotion::Parser::new();
    let mut buf = [0u8; 256];
    let mut reply = None;
    while reply.is_none() && begin.elapsed() < Duration::from_millis(300) {
        match std::io::Read::read(link, &mut buf) {
            Ok(n) => parser.push(&buf[..n], |f| {
                if let witmotion::Frame::Other { kind: witmotion::REGISTER_REPLY, data } = f {
                    reply = Some(data);
                }
            }),
            Err(e) if crate::nothing_yet(&e) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(reply.map(|d| {
        let reg = |i: usize| u16::from_le_bytes([d[2 * i], d[2 * i + 1]]);
        Registers { content: reg(0), rate_hz: witmotion::rate_of_code(reg(1)), baud: witmotion::baud_of_code(reg(2)) }
    }))
}

/// Send SAFE (the line protocol's safe state) until a HELLO comes, for a board's boot time
/// (a board the Firmata queries reset is up by now).
fn line_hello(link: &mut serialport::TTYPort) -> std::io::Result<Option<(u32, u8, u8, u8)>> {
    let begin = Instant::now();
    let mut splitter = LineSplitter::default();
    let mut asked: Option<Instant> = None;
    let mut buf = [0u8; 256];
    while begin.elapsed() < Duration::from_millis(1000) {
        if asked.is_none_or(|at| at.elapsed() >= Duration::from_millis(250)) {
            link.write_all(HostLine::Safe.encode().as_bytes())?;
            asked = Some(Instant::now());
        }
        let mut hello = None;
        match std::io::Read::read(link, &mut buf) {
            Ok(n) => splitter.push(&buf[..n], |l| {
                if let Ok(BoardLine::Hello { version, pumps, valves, adc }) = BoardLine::parse(l) {
                    hello = Some((version, pumps, valves, adc));
                }
            }),
            Err(e) if crate::nothing_yet(&e) => {}
            Err(e) => return Err(e),
        }
        if hello.is_some() {
            return Ok(hello);
        }
    }
    Ok(None)
}

impl Found {
    /// One line on what is there.
    pub fn describe(&self) -> String {
        match self {
            Found::Imu { heard, registers } => {
                let mut s = format!(
                    "a WitMotion sensor at {} baud, sending {} at {} Hz",
                    heard.baud,
                    heard.outputs(),
                    heard.output_rate_hz()
                );
                match registers {
                    Some(r) => {
                        s += &format!(
                            "; its registers: outputs {} (RSW {:#06x}), rate {}, baud {}",
                            r.outputs(),
                            r.content,
                            r.rate_hz.map_or("unknown".into(), |hz| format!("{hz} Hz")),
                            r.baud.map_or("unknown".into(), |b| b.to_string())
                        )
                    }
                    None => s += "; it did not answer a register read",
                }
                s
            }
            Found::Firmata { baud, identity } => format!(
                "a Firmata board at {baud} baud: {identity}; PWM on pins {}",
                list(&identity.capabilities.pins_with(PinMode::Pwm))
            ),
            Found::Line { baud, version, pumps, valves, adc } => format!(
                "a line-protocol board at {baud} baud: version {version}, {pumps} pump(s), {valves} valve(s), \
                 {adc} analog channel(s)"
            ),
            Found::Nothing { bytes: 0 } => "nothing answered (no bytes at all)".into(),
            Found::Nothing { bytes } => {
                format!("nothing known ({bytes} bytes that were neither WitMotion frames nor a board's answer)")
            }
        }
    }
}

fn list(pins: &[u8]) -> String {
    pins.iter().map(u8::to_string).collect::<Vec<_>>().join(", ")
}

/// The `[backend.hardware]` table for what was found, for a loop at `rate_hz`: the first
/// sensor as `imu` (set up at connect if it does not already send quaternions at that
/// rate), the first board as `board` (Firmata: its first two PWM pins as pumps and two
/// digital pins without PWM as valves; line protocol: its own counts). Without both, what
/// is missing.
pub fn snippet(found: &[(String, Found)], rate_hz: f64) -> Result<String, &'static str> {
    let imu = found.iter().find_map(|(p, f)| match f {
        Found::Imu { heard, .. } => Some((p, heard)),
        _ => None,
    });
    let board = found.iter().find_map(|(p, f)| match f {
        Found::Firmata { baud, identity } => {
            let caps = &identity.capabilities;
            let pwm = caps.pins_with(PinMode::Pwm);
            let pumps: Vec<u8> = pwm.iter().copied().filter(|p| [9, 10].contains(p)).collect();
            let pumps = if pumps.len() == 2 { pumps } else { pwm.iter().copied().take(2).collect() };
            // softtrack's default valve pins first, then other digital pins without PWM.
            let valves: Vec<u8> = [7, 8, 4, 2, 12, 13]
                .into_iter()
                .filter(|&p| caps.supports(p, PinMode::Output) && !pwm.contains(&p))
                .take(pumps.len())
                .collect();
            let valves = valves.iter().map(|v| format!("{{ pin = {v} }}")).collect::<Vec<_>>().join(", ");
            Some(format!(
                "board = {{ protocol = \"firmata\", port = \"{p}\", baud = {baud}, pumps = [{}], valves = [{valves}] }}",
                list(&pumps)
            ))
        }
        Found::Line { baud, pumps, valves, .. } => {
            let pumps: Vec<u8> = (0..*pumps).collect();
            let valves = (0..*valves).map(|v| format!("{{ pin = {v} }}")).collect::<Vec<_>>().join(", ");
            Some(format!(
                "board = {{ protocol = \"line\", port = \"{p}\", baud = {baud}, pumps = [{}], valves = [{valves}] }}",
                list(&pumps)
            ))
        }
        _ => None,
    });
    let ((imu_port, heard), board) = match (imu, board) {
        (Some(imu), Some(board)) => (imu, board),
        (None, None) => return Err("no WitMotion sensor and no board"),
        (None, Some(_)) => return Err("no WitMotion sensor"),
        (Some(_), None) => return Err("no board (StandardFirmata or line protocol)"),
    };
    let ready = heard.sends_quaternions() && (0.8 * rate_hz..=1.25 * rate_hz).contains(&heard.rate_hz(0x59));
    let imu = if ready {
        format!("imu = {{ port = \"{imu_port}\", baud = {} }}", heard.baud)
    } else {
        let line = detect::configure_line("imu", heard.baud, rate_hz);
        let configure = line.trim_start_matches("imu.configure = ");
        format!("imu = {{ port = \"{imu_port}\", baud = {}, configure = {configure} }}", heard.baud)
    };
    Ok(format!("[backend]\nkind = \"hardware\"\n\n[backend.hardware]\n{imu}\n{board}\n"))
}
