//! The softtrack line protocol, for boards with custom firmware.
//!
//! Plain ASCII lines, one message each, ended by `\n`, with an NMEA-style checksum: `*` and
//! the XOR of every byte before it as two hex digits. A receiver ignores a line whose checksum
//! does not match. What Firmata lacks and this adds is the heartbeat: the host sends
//! `HB <seq>` every cycle, and a board that hears no valid line for its watchdog time turns
//! every pump off and vents every valve by itself, then reports `VENTED watchdog`.
//!
//! Host to board:
//!
//! | line | meaning |
//! |---|---|
//! | `PWM <pump> <percent>` | pump duty, 0 to 100, up to one decimal |
//! | `VALVE <valve> HOLD` / `VALVE <valve> VENT` | close a valve to hold pressure, or open it to vent |
//! | `SAFE` | every pump 0, every valve vented |
//! | `HB <seq>` | heartbeat; the board answers `ACK <seq>` |
//! | `WDT <ms>` | set the watchdog time, 20 to 5000 ms (default 200) |
//!
//! Board to host:
//!
//! | line | meaning |
//! |---|---|
//! | `HELLO softtrack-line <version> pumps=<n> valves=<n> adc=<n>` | sent at power-up and after `SAFE` (version 1 boards have no `adc=`) |
//! | `ACK <seq>` | the heartbeat `seq` was heard |
//! | `ADC <v0> <v1> …` | right after each `ACK`, one raw reading (0 to 1023) per analog channel of the HELLO, at most [`MAX_ADC`]; none for `adc=0` |
//! | `VENTED <reason>` | the board put itself in the safe state (`watchdog`, or after a reset `chip-watchdog`, `brown-out`, …) |
//! | `ERR <text>` | a line was understood but refused |
//!
//! Example: `PWM 0 42.5*67\n` sets pump 0 to 42.5 %.
//!
//! Version 2 added the analog channels (`adc=` and `ADC`), which carry the angle sensors a
//! board reads (a potentiometer, a bend sensor); a host takes a version 1 board as one with
//! no channels.

use std::fmt::Write as _;

/// The protocol version in HELLO.
pub const VERSION: u32 = 2;
/// The oldest version a host still drives (no analog channels).
pub const OLDEST_VERSION: u32 = 1;
/// The most analog channels an `ADC` line carries.
pub const MAX_ADC: usize = 8;
/// The largest raw reading: a 10-bit converter.
pub const ADC_MAX: u16 = 1023;
/// Longest line accepted, checksum included; longer input is dropped up to the next newline.
pub const MAX_LINE: usize = 96;

#[derive(Clone, Debug, PartialEq)]
pub enum HostLine {
    Pwm { pump: u8, percent: f64 },
    Valve { valve: u8, vent: bool },
    Safe,
    Heartbeat { seq: u32 },
    Watchdog { ms: u32 },
}

#[derive(Clone, Debug, PartialEq)]
pub enum BoardLine {
    Hello { version: u32, pumps: u8, valves: u8, adc: u8 },
    Ack { seq: u32 },
    Adc { values: Vec<u16> },
    Vented { reason: String },
    Error { text: String },
}

/// Why a line was rejected.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    #[error("no checksum")]
    NoChecksum,
    #[error("checksum {got:02X} does not match {want:02X}")]
    Checksum { got: u8, want: u8 },
    #[error("unknown or malformed line `{0}`")]
    Malformed(String),
}

fn xor(body: &str) -> u8 {
    body.bytes().fold(0, |x, b| x ^ b)
}

/// `body*XX\n`.
fn framed(body: &str) -> String {
    let mut s = String::with_capacity(body.len() + 4);
    s.push_str(body);
    let _ = writeln!(s, "*{:02X}", xor(body));
    s
}

/// The body of a line after checking its checksum (the line without its `\n`).
fn body(line: &str) -> Result<&str, LineError> {
    let line = line.trim_end_matches(['\r', '\n']);
    let (body, sum) = line.rsplit_once('*').ok_or(LineError::NoChecksum)?;
    // Exactly two upper-case hex digits, so that no flipped bit turns one checksum into an
    // equal one ('A' and 'a' differ by one bit).
    if sum.len() != 2 || !sum.bytes().all(|c| c.is_ascii_digit() || (b'A'..=b'F').contains(&c)) {
        return Err(LineError::Malformed(line.to_string()));
    }
    let got = u8::from_str_radix(sum, 16).map_err(|_| LineError::Malformed(line.to_string()))?;
    let want = xor(body);
    if got != want {
        return Err(LineError::Checksum { got, want });
    }
    Ok(body)
}

fn malformed(body: &str) -> LineError {
    LineError::Malformed(body.to_string())
}

impl HostLine {
    pub fn encode(&self) -> String {
        framed(&match self {
            // One decimal is the resolution of an 8-bit PWM (0.4 %) and keeps lines short.
            HostLine::Pwm { pump, percent } => format!("PWM {pump} {percent:.1}"),
            HostLine::Valve { valve, vent } => format!("VALVE {valve} {}", if *vent { "VENT" } else { "HOLD" }),
            HostLine::Safe => "SAFE".to_string(),
            HostLine::Heartbeat { seq } => format!("HB {seq}"),
            HostLine::Watchdog { ms } => format!("WDT {ms}"),
        })
    }

    pub fn parse(line: &str) -> Result<HostLine, LineError> {
        let b = body(line)?;
        let mut w = b.split(' ');
        let m = || malformed(b);
        let line = match (w.next(), w.next(), w.next()) {
            (Some("PWM"), Some(p), Some(x)) => {
                let percent: f64 = x.parse().map_err(|_| m())?;
                if !(0.0..=100.0).contains(&percent) {
                    return Err(m());
                }
                HostLine::Pwm { pump: p.parse().map_err(|_| m())?, percent }
            }
            (Some("VALVE"), Some(v), Some(state @ ("VENT" | "HOLD"))) => {
                HostLine::Valve { valve: v.parse().map_err(|_| m())?, vent: state == "VENT" }
            }
            (Some("SAFE"), None, None) => HostLine::Safe,
            (Some("HB"), Some(s), None) => HostLine::Heartbeat { seq: s.parse().map_err(|_| m())? },
            (Some("WDT"), Some(ms), None) => {
                let ms: u32 = ms.parse().map_err(|_| m())?;
                if !(20..=5000).contains(&ms) {
                    return Err(m());
                }
                HostLine::Watchdog { ms }
            }
            _ => return Err(m()),
        };
        if w.next().is_some() { Err(m()) } else { Ok(line) }
    }
}

impl BoardLine {
    pub fn encode(&self) -> String {
        framed(&match self {
            BoardLine::Hello { version, pumps, valves, adc } if *version == OLDEST_VERSION && *adc == 0 => {
                format!("HELLO softtrack-line {version} pumps={pumps} valves={valves}")
            }
            BoardLine::Hello { version, pumps, valves, adc } => {
                format!("HELLO softtrack-line {version} pumps={pumps} valves={valves} adc={adc}")
            }
            BoardLine::Ack { seq } => format!("ACK {seq}"),
            BoardLine::Adc { values } => values.iter().fold("ADC".to_string(), |mut s, v| {
                let _ = write!(s, " {v}");
                s
            }),
            BoardLine::Vented { reason } => format!("VENTED {reason}"),
            BoardLine::Error { text } => format!("ERR {text}"),
        })
    }

    pub fn parse(line: &str) -> Result<BoardLine, LineError> {
        let b = body(line)?;
        let m = || malformed(b);
        let (word, rest) = b.split_once(' ').unwrap_or((b, ""));
        Ok(match word {
            "HELLO" => {
                let mut w = rest.split(' ');
                let (Some("softtrack-line"), Some(v), Some(p), Some(va), a, None) =
                    (w.next(), w.next(), w.next(), w.next(), w.next(), w.next())
                else {
                    return Err(m());
                };
                let field = |s: &str, key: &str| s.strip_prefix(key).and_then(|n| n.parse().ok());
                let version: u32 = v.parse().map_err(|_| m())?;
                // Version 1 has no channels; from version 2 on, adc= is there.
                let adc = match a {
                    None if version == OLDEST_VERSION => 0,
                    Some(a) if version > OLDEST_VERSION => {
                        field(a, "adc=").filter(|&n| usize::from(n) <= MAX_ADC).ok_or_else(m)?
                    }
                    _ => return Err(m()),
                };
                BoardLine::Hello {
                    version,
                    pumps: field(p, "pumps=").ok_or_else(m)?,
                    valves: field(va, "valves=").ok_or_else(m)?,
                    adc,
                }
            }
            "ACK" => BoardLine::Ack { seq: rest.parse().map_err(|_| m())? },
            "ADC" if !rest.is_empty() => {
                let values: Vec<u16> = rest
                    .split(' ')
                    .map(|v| v.parse().ok().filter(|&v| v <= ADC_MAX).ok_or_else(m))
                    .collect::<Result<_, _>>()?;
                if values.len() > MAX_ADC {
                    return Err(m());
                }
                BoardLine::Adc { values }
            }
            "VENTED" if !rest.is_empty() => BoardLine::Vented { reason: rest.to_string() },
            "ERR" => BoardLine::Error { text: rest.to_string() },
            _ => return Err(m()),
        })
    }
}

/// Splits a byte stream into lines of at most [`MAX_LINE`] bytes; an over-long line is
/// dropped whole, up to its newline.
#[derive(Clone, Debug, Default)]
pub struct LineSplitter {
    buf: Vec<u8>,
    overflow: bool,
    /// Lines dropped for length or for not being ASCII.
    pub dropped: u64,
}

impl LineSplitter {
    pub fn push(&mut self, bytes: &[u8], mut out: impl FnMut(&str)) {
        for &b in bytes {
            if b == b'\n' {
                if self.overflow || !self.buf.is_ascii() {
                    self.dropped += 1;
                } else if let Ok(s) = std::str::from_utf8(&self.buf) {
                    out(s);
                }
                self.buf.clear();
                self.overflow = false;
            } else if self.buf.len() < MAX_LINE {
                self.buf.push(b);
            } else {
                self.overflow = true;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn lines_carry_an_xor_checksum() {
        assert_eq!(HostLine::Safe.encode(), format!("SAFE*{:02X}\n", b'S' ^ b'A' ^ b'F' ^ b'E'));
        assert_eq!(
            HostLine::Pwm { pump: 0, percent: 42.5 }.encode(),
            format!("PWM 0 42.5*{:02X}\n", xor("PWM 0 42.5"))
        );
        assert_eq!(HostLine::parse("SAFE*0A"), Err(LineError::Checksum { got: 0x0A, want: xor("SAFE") }));
        assert_eq!(HostLine::parse("SAFE"), Err(LineError::NoChecksum));
    }

    #[test]
    fn the_documented_example_is_exact() {
        assert_eq!(HostLine::Pwm { pump: 0, percent: 42.5 }.encode(), "PWM 0 42.5*67\n");
    }

    #[test]
    fn out_of_range_values_are_refused() {
        for body in ["PWM 0 100.5", "PWM 0 -1", "WDT 5", "VALVE 1 OPEN", "PWM 0 1 2", "FLY 1"] {
            let line = framed(body);
            assert!(matches!(HostLine::parse(&line), Err(LineError::Malformed(_))), "{body}");
        }
    }

    #[test]
    fn board_lines_round_trip() {
        for l in [
            BoardLine::Hello { version: VERSION, pumps: 4, valves: 4, adc: 4 },
            BoardLine::Hello { version: OLDEST_VERSION, pumps: 2, valves: 2, adc: 0 },
            BoardLine::Ack { seq: 4_000_000_000 },
            BoardLine::Adc { values: vec![0, 512, 1023] },
            BoardLine::Vented { reason: "watchdog".into() },
            BoardLine::Error { text: "pump 7 does not exist".into() },
        ] {
            assert_eq!(BoardLine::parse(&l.encode()), Ok(l));
        }
    }

    /// What the firmware sends, byte for byte (firmware/line-board/test checks its side).
    #[test]
    fn a_version_2_hello_names_its_channels_and_adc_lines_are_checked() {
        assert_eq!(
            BoardLine::parse(&framed("HELLO softtrack-line 2 pumps=4 valves=4 adc=4")),
            Ok(BoardLine::Hello { version: 2, pumps: 4, valves: 4, adc: 4 })
        );
        assert_eq!(
            BoardLine::parse(&framed("HELLO softtrack-line 1 pumps=2 valves=2")),
            Ok(BoardLine::Hello { version: 1, pumps: 2, valves: 2, adc: 0 })
        );
        for body in ["HELLO softtrack-line 2 pumps=4 valves=4", "HELLO softtrack-line 1 pumps=2 valves=2 adc=1"] {
            assert!(BoardLine::parse(&framed(body)).is_err(), "{body}");
        }
        assert_eq!(
            BoardLine::parse(&framed("ADC 204 252 675 884")),
            Ok(BoardLine::Adc { values: vec![204, 252, 675, 884] })
        );
        for body in ["ADC", "ADC 1024", "ADC 1  2", "ADC -1", "ADC 0 0 0 0 0 0 0 0 0"] {
            assert!(BoardLine::parse(&framed(body)).is_err(), "{body}");
        }
    }

    #[test]
    fn splitter_drops_over_long_lines_whole() {
        let mut s = LineSplitter::default();
        let mut got = Vec::new();
        let long = "X".repeat(MAX_LINE + 10);
        let stream = format!("{}{long}\n{}", HostLine::Safe.encode(), HostLine::Heartbeat { seq: 1 }.encode());
        s.push(stream.as_bytes(), |l| got.push(HostLine::parse(l)));
        assert_eq!(got, [Ok(HostLine::Safe), Ok(HostLine::Heartbeat { seq: 1 })]);
        assert_eq!(s.dropped, 1);
    }

    fn host_line() -> impl Strategy<Value = HostLine> {
        prop_oneof![
            (any::<u8>(), 0u32..=1000).prop_map(|(pump, d)| HostLine::Pwm { pump, percent: f64::from(d) / 10.0 }),
            (any::<u8>(), any::<bool>()).prop_map(|(valve, vent)| HostLine::Valve { valve, vent }),
            Just(HostLine::Safe),
            any::<u32>().prop_map(|seq| HostLine::Heartbeat { seq }),
            (20u32..=5000).prop_map(|ms| HostLine::Watchdog { ms }),
        ]
    }

    proptest! {
        #[test]
        fn host_lines_round_trip_through_the_splitter(lines in prop::collection::vec(host_line(), 0..20), chunk in 1usize..20) {
            let bytes: String = lines.iter().map(HostLine::encode).collect();
            let mut s = LineSplitter::default();
            let mut got = Vec::new();
            for piece in bytes.as_bytes().chunks(chunk) {
                s.push(piece, |l| got.push(HostLine::parse(l).unwrap()));
            }
            prop_assert_eq!(got, lines);
        }

        /// A single flipped bit anywhere in a line's body or checksum is caught.
        #[test]
        fn one_bit_flip_is_rejected(l in host_line(), pos in any::<prop::sample::Index>(), bit in 0u8..7) {
            let line = l.encode();
            let mut bytes = line.trim_end().as_bytes().to_vec();
            let i = pos.index(bytes.len());
            bytes[i] ^= 1 << bit;
            if let Ok(s) = std::str::from_utf8(&bytes) {
                prop_assert_ne!(HostLine::parse(s), Ok(l));
            }
        }

        #[test]
        fn arbitrary_text_does_not_panic(s in "\\PC{0,120}") {
            let _ = HostLine::parse(&s);
            let _ = BoardLine::parse(&s);
        }
    }
}
