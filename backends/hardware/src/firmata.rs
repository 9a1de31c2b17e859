//! The Firmata protocol (v2.x), which StandardFirmata gives any Arduino-class board: the
//! default way to drive the pneumatic board's pumps (PWM) and valves (digital outputs).
//!
//! Firmata is framed like MIDI: a message starts with a command byte (high bit set) and
//! carries 7-bit data bytes; a sysex runs from 0xF0 to 0xF7. Both directions use the same
//! framing, so one [`Message`] type and one [`Parser`] serve the host and the emulator.

pub const DIGITAL_MESSAGE: u8 = 0x90;
pub const ANALOG_MESSAGE: u8 = 0xE0;
pub const REPORT_ANALOG: u8 = 0xC0;
pub const REPORT_DIGITAL: u8 = 0xD0;
pub const SET_PIN_MODE: u8 = 0xF4;
pub const SET_DIGITAL_PIN_VALUE: u8 = 0xF5;
pub const REPORT_VERSION: u8 = 0xF9;
pub const SYSTEM_RESET: u8 = 0xFF;
pub const START_SYSEX: u8 = 0xF0;
pub const END_SYSEX: u8 = 0xF7;
/// Sysex commands.
pub const EXTENDED_ANALOG: u8 = 0x6F;
pub const REPORT_FIRMWARE: u8 = 0x79;
pub const CAPABILITY_QUERY: u8 = 0x6B;
pub const CAPABILITY_RESPONSE: u8 = 0x6C;
pub const STRING_DATA: u8 = 0x71;
/// Ends one pin's list in a CAPABILITY_RESPONSE.
const END_OF_PIN: u8 = 0x7F;

/// Pin modes of SET_PIN_MODE.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum PinMode {
    Input = 0,
    Output = 1,
    Analog = 2,
    Pwm = 3,
    Servo = 4,
    I2c = 6,
    Pullup = 11,
}

impl PinMode {
    /// The protocol's name of a mode number, for messages.
    pub fn name(mode: u8) -> String {
        match mode {
            0 => "INPUT".into(),
            1 => "OUTPUT".into(),
            2 => "ANALOG".into(),
            3 => "PWM".into(),
            4 => "SERVO".into(),
            5 => "SHIFT".into(),
            6 => "I2C".into(),
            7 => "ONEWIRE".into(),
            8 => "STEPPER".into(),
            9 => "ENCODER".into(),
            10 => "SERIAL".into(),
            11 => "PULLUP".into(),
            m => format!("mode {m:#04x}"),
        }
    }
}

/// A CAPABILITY_RESPONSE: for each pin, from 0, the modes it supports with their resolution
/// in bits.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Capabilities {
    pub pins: Vec<Vec<(u8, u8)>>,
}

impl Capabilities {
    /// From a CAPABILITY_RESPONSE's payload: `mode, resolution` pairs, each pin's list ended
    /// by 0x7F. `None` if a list is cut in the middle of a pair.
    pub fn parse(data: &[u8]) -> Option<Capabilities> {
        let mut pins = Vec::new();
        let mut pin = Vec::new();
        let mut i = 0;
        while i < data.len() {
            if data[i] == END_OF_PIN {
                pins.push(std::mem::take(&mut pin));
                i += 1;
            } else {
                pin.push((data[i], *data.get(i + 1)?));
                i += 2;
            }
        }
        pin.is_empty().then_some(Capabilities { pins })
    }

    /// The CAPABILITY_RESPONSE sysex that carries these.
    pub fn message(&self) -> Message {
        let mut data = Vec::new();
        for pin in &self.pins {
            for &(mode, resolution) in pin {
                data.extend_from_slice(&[mode & 0x7F, resolution & 0x7F]);
            }
            data.push(END_OF_PIN);
        }
        Message::Sysex { command: CAPABILITY_RESPONSE, data }
    }

    /// Whether `pin` supports `mode`.
    pub fn supports(&self, pin: u8, mode: PinMode) -> bool {
        self.pins.get(usize::from(pin)).is_some_and(|modes| modes.iter().any(|&(m, _)| m == mode as u8))
    }

    /// The modes of `pin`, by name ("INPUT, OUTPUT, PWM"), or why there are none.
    pub fn describe(&self, pin: u8) -> String {
        match self.pins.get(usize::from(pin)) {
            None => format!("the board has no pin {pin} (it has {} pins)", self.pins.len()),
            Some(modes) if modes.is_empty() => format!("pin {pin} supports no mode (it is in use, e.g. RX/TX)"),
            Some(modes) => format!(
                "pin {pin} supports {}",
                modes.iter().map(|&(m, _)| PinMode::name(m)).collect::<Vec<_>>().join(", ")
            ),
        }
    }

    /// Every pin that supports `mode`.
    pub fn pins_with(&self, mode: PinMode) -> Vec<u8> {
        (0..self.pins.len()).filter(|&p| self.supports(p as u8, mode)).map(|p| p as u8).collect()
    }
}

/// One Firmata message, in either direction.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Message {
    /// The 8 pins of `port` (pins 8·port .. 8·port+7) as a bit mask.
    DigitalPort {
        port: u8,
        mask: u8,
    },
    /// A 14-bit value on `pin`: PWM duty (0..255 on an 8-bit PWM) to the board, an analog
    /// reading from it. Pins above 15 travel as an EXTENDED_ANALOG sysex.
    Analog {
        pin: u8,
        value: u16,
    },
    SetPinMode {
        pin: u8,
        mode: u8,
    },
    SetDigitalPin {
        pin: u8,
        high: bool,
    },
    ReportAnalog {
        pin: u8,
        enable: bool,
    },
    ReportDigital {
        port: u8,
        enable: bool,
    },
    /// To the board: ask for the version; from it: the version.
    Version {
        major: u8,
        minor: u8,
    },
    /// Ask for (empty name) or report the firmware name and version.
    Firmware {
        major: u8,
        minor: u8,
        name: String,
    },
    SystemReset,
    /// Any other sysex, its 7-bit payload as received.
    Sysex {
        command: u8,
        data: Vec<u8>,
    },
}

fn lsb_msb(v: u16) -> [u8; 2] {
    [(v & 0x7F) as u8, ((v >> 7) & 0x7F) as u8]
}

impl Message {
    /// Append the wire bytes of this message.
    pub fn encode(&self, out: &mut Vec<u8>) {
        match self {
            Message::DigitalPort { port, mask } => {
                out.push(DIGITAL_MESSAGE | (port & 0x0F));
                out.extend_from_slice(&lsb_msb(u16::from(*mask)));
            }
            Message::Analog { pin, value } if *pin < 16 => {
                out.push(ANALOG_MESSAGE | pin);
                out.extend_from_slice(&lsb_msb(*value));
            }
            Message::Analog { pin, value } => {
                out.extend_from_slice(&[START_SYSEX, EXTENDED_ANALOG, pin & 0x7F]);
                out.extend_from_slice(&lsb_msb(*value));
                out.push(END_SYSEX);
            }
            Message::SetPinMode { pin, mode } => out.extend_from_slice(&[SET_PIN_MODE, pin & 0x7F, mode & 0x7F]),
            Message::SetDigitalPin { pin, high } => {
                out.extend_from_slice(&[SET_DIGITAL_PIN_VALUE, pin & 0x7F, u8::from(*high)]);
            }
            Message::ReportAnalog { pin, enable } => {
                out.extend_from_slice(&[REPORT_ANALOG | (pin & 0x0F), u8::from(*enable)])
            }
            Message::ReportDigital { port, enable } => {
                out.extend_from_slice(&[REPORT_DIGITAL | (port & 0x0F), u8::from(*enable)]);
            }
            Message::Version { major, minor } => out.extend_from_slice(&[REPORT_VERSION, major & 0x7F, minor & 0x7F]),
            Message::Firmware { major, minor, name } => {
                out.extend_from_slice(&[START_SYSEX, REPORT_FIRMWARE]);
                if !(name.is_empty() && *major == 0 && *minor == 0) {
                    out.extend_from_slice(&[major & 0x7F, minor & 0x7F]);
                    // Each character as two 7-bit bytes, LSB first: 14 bits per character.
                    for c in name.chars() {
                        let v = u32::from(c);
                        out.extend_from_slice(&[(v & 0x7F) as u8, ((v >> 7) & 0x7F) as u8]);
                    }
                }
                out.push(END_SYSEX);
            }
            Message::SystemReset => out.push(SYSTEM_RESET),
            Message::Sysex { command, data } => {
                out.extend_from_slice(&[START_SYSEX, command & 0x7F]);
                out.extend(data.iter().map(|b| b & 0x7F));
                out.push(END_SYSEX);
            }
        }
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = Vec::new();
        self.encode(&mut v);
        v
    }
}

/// How many data bytes follow a command byte, for the fixed-length commands.
fn data_len(command: u8) -> Option<usize> {
    match command & 0xF0 {
        DIGITAL_MESSAGE | ANALOG_MESSAGE => Some(2),
        REPORT_ANALOG | REPORT_DIGITAL => Some(1),
        _ => match command {
            SET_PIN_MODE | SET_DIGITAL_PIN_VALUE | REPORT_VERSION => Some(2),
            SYSTEM_RESET => Some(0),
            _ => None,
        },
    }
}

/// Longest sysex accepted; longer ones are dropped as garbage.
const MAX_SYSEX: usize = 1024;

/// A streaming parser for either direction. Data bytes with no command before them, unknown
/// commands and messages cut off by a new command byte are dropped and counted, and parsing
/// goes on with the next command byte.
#[derive(Clone, Debug, Default)]
pub struct Parser {
    command: Option<u8>,
    data: Vec<u8>,
    in_sysex: bool,
    /// Bytes dropped as not part of any well-formed message.
    pub dropped: u64,
}

impl Parser {
    pub fn new() -> Parser {
        Parser::default()
    }

    pub fn push(&mut self, bytes: &[u8], mut out: impl FnMut(Message)) {
        for &b in bytes {
            if self.in_sysex {
                match b {
                    END_SYSEX => {
                        self.in_sysex = false;
                        if let Some(m) = sysex(&self.data) {
                            out(m);
                        } else {
                            self.dropped += self.data.len() as u64 + 2;
                        }
                        self.data.clear();
                    }
                    b if b & 0x80 != 0 => {
                        // A command byte inside a sysex: the sysex was cut off.
                        self.dropped += self.data.len() as u64 + 1;
                        self.in_sysex = false;
                        self.data.clear();
                        self.start(b, &mut out);
                    }
                    b if self.data.len() < MAX_SYSEX => self.data.push(b),
                    _ => {
                        self.dropped += self.data.len() as u64 + 2;
                        self.in_sysex = false;
                        self.data.clear();
                    }
                }
                continue;
            }
            if b & 0x80 != 0 {
                if self.command.is_some() {
                    self.dropped += self.data.len() as u64 + 1;
                }
                self.start(b, &mut out);
                continue;
            }
            match self.command {
                None => self.dropped += 1,
                Some(c) => {
                    self.data.push(b);
                    if Some(self.data.len()) == data_len(c) {
                        out(fixed(c, &self.data));
                        self.command = None;
                        self.data.clear();
                    }
                }
            }
        }
    }

    fn start(&mut self, b: u8, out: &mut impl FnMut(Message)) {
        self.data.clear();
        self.command = None;
        if b == START_SYSEX {
            self.in_sysex = true;
        } else if b == SYSTEM_RESET {
            out(Message::SystemReset);
        } else if data_len(b).is_some() {
            self.command = Some(b);
        } else {
            self.dropped += 1;
        }
    }

    pub fn messages(&mut self, bytes: &[u8]) -> Vec<Message> {
        let mut v = Vec::new();
        self.push(bytes, |m| v.push(m));
        v
    }
}

fn fixed(c: u8, d: &[u8]) -> Message {
    let value = || u16::from(d[0]) | (u16::from(d[1]) << 7);
    match c & 0xF0 {
        DIGITAL_MESSAGE => Message::DigitalPort { port: c & 0x0F, mask: (value() & 0xFF) as u8 },
        ANALOG_MESSAGE => Message::Analog { pin: c & 0x0F, value: value() },
        REPORT_ANALOG => Message::ReportAnalog { pin: c & 0x0F, enable: d[0] != 0 },
        REPORT_DIGITAL => Message::ReportDigital { port: c & 0x0F, enable: d[0] != 0 },
        _ => match c {
            SET_PIN_MODE => Message::SetPinMode { pin: d[0], mode: d[1] },
            SET_DIGITAL_PIN_VALUE => Message::SetDigitalPin { pin: d[0], high: d[1] != 0 },
            _ => Message::Version { major: d[0], minor: d[1] },
        },
    }
}

fn sysex(d: &[u8]) -> Option<Message> {
    let (&command, rest) = d.split_first()?;
    Some(match command {
        REPORT_FIRMWARE if rest.is_empty() => Message::Firmware { major: 0, minor: 0, name: String::new() },
        REPORT_FIRMWARE if rest.len() >= 2 && rest.len() % 2 == 0 => {
            // Each pair is one 14-bit character (ASCII in practice). Every 14-bit value is a
            // Unicode scalar value, so the name decodes without loss whatever the board sent.
            let name = rest[2..]
                .chunks(2)
                .map(|c| char::from_u32(u32::from(c[0]) | (u32::from(c[1]) << 7)).expect("below the surrogates"))
                .collect();
            Message::Firmware { major: rest[0], minor: rest[1], name }
        }
        EXTENDED_ANALOG if rest.len() >= 2 => {
            let value = rest[1..].iter().take(2).enumerate().fold(0u16, |v, (i, b)| v | (u16::from(*b) << (7 * i)));
            Message::Analog { pin: rest[0], value }
        }
        command => Message::Sysex { command, data: rest.to_vec() },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Found by the `firmata_messages` fuzz target: a firmware name whose 7-bit pairs were not
    /// ASCII was folded to 8 bits and decoded as lossy UTF-8, so it re-encoded to different
    /// (and longer) bytes.
    #[test]
    fn regression_firmware_name_of_any_14_bit_characters_round_trips() {
        let bytes = [START_SYSEX, REPORT_FIRMWARE, 2, 5, 0x66, 0x66, 0x7F, 0x01, b'S', 0, END_SYSEX];
        let m = Parser::new().messages(&bytes);
        let [Message::Firmware { major: 2, minor: 5, name }] = &m[..] else { panic!("{m:?}") };
        assert_eq!(name.chars().map(u32::from).collect::<Vec<_>>(), [0x66 | 0x66 << 7, 0xFF, u32::from(b'S')]);
        assert_eq!(m[0].to_bytes(), bytes);
    }

    #[test]
    fn known_messages_have_the_protocol_bytes() {
        // PWM 200 on pin 9: 0xE9, 200 & 0x7F = 0x48, 200 >> 7 = 1.
        assert_eq!(Message::Analog { pin: 9, value: 200 }.to_bytes(), [0xE9, 0x48, 0x01]);
        assert_eq!(Message::SetPinMode { pin: 9, mode: PinMode::Pwm as u8 }.to_bytes(), [0xF4, 9, 3]);
        // Port 1 (pins 8..15), pins 8 and 15 high: mask 0x81 → 0x01, 0x01.
        assert_eq!(Message::DigitalPort { port: 1, mask: 0x81 }.to_bytes(), [0x91, 0x01, 0x01]);
        assert_eq!(Message::Version { major: 2, minor: 5 }.to_bytes(), [0xF9, 2, 5]);
        assert_eq!(Message::Analog { pin: 20, value: 255 }.to_bytes(), [0xF0, 0x6F, 20, 0x7F, 0x01, 0xF7]);
        assert_eq!(
            Message::Firmware { major: 2, minor: 5, name: "SF".into() }.to_bytes(),
            [0xF0, 0x79, 2, 5, b'S', 0, b'F', 0, 0xF7]
        );
    }

    #[test]
    fn board_greeting_parses() {
        let mut bytes = Message::Version { major: 2, minor: 5 }.to_bytes();
        Message::Firmware { major: 2, minor: 5, name: "StandardFirmata.ino".into() }.encode(&mut bytes);
        let got = Parser::new().messages(&bytes);
        assert_eq!(
            got,
            [
                Message::Version { major: 2, minor: 5 },
                Message::Firmware { major: 2, minor: 5, name: "StandardFirmata.ino".into() },
            ]
        );
    }

    #[test]
    fn cut_off_messages_are_dropped_and_parsing_goes_on() {
        // A stray data byte, an analog message cut by a new command, a sysex cut by a command.
        let bytes = [0x12, 0xE9, 0x48, 0xF4, 9, 3, 0xF0, 0x79, 2, 0xE3, 0x10, 0x00];
        let mut p = Parser::new();
        let got = p.messages(&bytes);
        assert_eq!(got, [Message::SetPinMode { pin: 9, mode: 3 }, Message::Analog { pin: 3, value: 0x10 }]);
        assert!(p.dropped >= 4, "{}", p.dropped);
    }

    fn message() -> impl Strategy<Value = Message> {
        prop_oneof![
            (0u8..16, any::<u8>()).prop_map(|(port, mask)| Message::DigitalPort { port, mask }),
            (0u8..128, 0u16..16384).prop_map(|(pin, value)| Message::Analog { pin, value }),
            (0u8..128, 0u8..128).prop_map(|(pin, mode)| Message::SetPinMode { pin, mode }),
            (0u8..128, any::<bool>()).prop_map(|(pin, high)| Message::SetDigitalPin { pin, high }),
            (0u8..128, 0u8..128).prop_map(|(major, minor)| Message::Version { major, minor }),
            (1u8..128, 0u8..128, "[ -~]{0,20}").prop_map(|(major, minor, name)| Message::Firmware {
                major,
                minor,
                name
            }),
        ]
    }

    proptest! {
        /// Any sequence of messages, encoded and fed in pieces of any size, parses back to itself.
        #[test]
        fn encode_parse_round_trip(msgs in prop::collection::vec(message(), 0..30), chunk in 1usize..16) {
            let mut bytes = Vec::new();
            for m in &msgs {
                m.encode(&mut bytes);
            }
            let mut p = Parser::new();
            let mut got = Vec::new();
            for piece in bytes.chunks(chunk) {
                p.push(piece, |m| got.push(m));
            }
            prop_assert_eq!(got, msgs);
            prop_assert_eq!(p.dropped, 0);
        }

        /// Arbitrary bytes never panic the parser.
        #[test]
        fn arbitrary_bytes_do_not_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
            let _ = Parser::new().messages(&bytes);
        }
    }
}
