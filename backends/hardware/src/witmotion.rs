//! The WitMotion standard serial protocol.
//!
//! Sensor to host: 11-byte frames `0x55, type, 8 data bytes, sum`, where `sum` is the low
//! byte of the sum of the first ten bytes and the data are four little-endian int16 fields.
//! Host to sensor: 5-byte commands `FF AA reg lo hi`.

/// The frame header byte.
pub const HEADER: u8 = 0x55;
/// Bytes in one frame.
pub const FRAME_LEN: usize = 11;

/// Full scales of the int16 fields (32768 counts).
pub const ACCEL_FULL_SCALE_G: f64 = 16.0;
pub const GYRO_FULL_SCALE_DEG_PER_S: f64 = 2000.0;
pub const ANGLE_FULL_SCALE_DEG: f64 = 180.0;

/// One decoded frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Frame {
    /// 0x50: the sensor's clock.
    Time { year: u8, month: u8, day: u8, hour: u8, minute: u8, second: u8, millisecond: u16 },
    /// 0x51: acceleration in g (±16 g) and temperature in °C.
    Acceleration { g: [f64; 3], temperature_c: f64 },
    /// 0x52: angular velocity in °/s (±2000 °/s); the last field is voltage or temperature
    /// depending on the model, kept raw.
    AngularVelocity { deg_per_s: [f64; 3], extra: i16 },
    /// 0x53: roll, pitch, yaw in degrees (±180°); the last field is the firmware version or
    /// temperature depending on the model, kept raw.
    Angle { deg: [f64; 3], extra: i16 },
    /// 0x59: orientation quaternion (w, x, y, z), each field / 32768.
    Quaternion { wxyz: [f64; 4] },
    /// Any other type with a valid sum (magnetic field, pressure, GPS…), undecoded.
    Other { kind: u8, data: [u8; 8] },
}

fn i16_at(d: &[u8; 8], i: usize) -> i16 {
    i16::from_le_bytes([d[2 * i], d[2 * i + 1]])
}

fn scaled(d: &[u8; 8], i: usize, full_scale: f64) -> f64 {
    f64::from(i16_at(d, i)) / 32768.0 * full_scale
}

/// The low byte of the sum of `bytes`.
pub fn checksum(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0u8, |s, b| s.wrapping_add(*b))
}

impl Frame {
    /// Decode the type byte and data of a frame whose sum was already checked.
    pub fn decode(kind: u8, d: [u8; 8]) -> Frame {
        match kind {
            0x50 => Frame::Time {
                year: d[0],
                month: d[1],
                day: d[2],
                hour: d[3],
                minute: d[4],
                second: d[5],
                millisecond: u16::from_le_bytes([d[6], d[7]]),
            },
            0x51 => Frame::Acceleration {
                g: [0, 1, 2].map(|i| scaled(&d, i, ACCEL_FULL_SCALE_G)),
                temperature_c: f64::from(i16_at(&d, 3)) / 100.0,
            },
            0x52 => Frame::AngularVelocity {
                deg_per_s: [0, 1, 2].map(|i| scaled(&d, i, GYRO_FULL_SCALE_DEG_PER_S)),
                extra: i16_at(&d, 3),
            },
            0x53 => Frame::Angle { deg: [0, 1, 2].map(|i| scaled(&d, i, ANGLE_FULL_SCALE_DEG)), extra: i16_at(&d, 3) },
            0x59 => Frame::Quaternion { wxyz: [0, 1, 2, 3].map(|i| f64::from(i16_at(&d, i)) / 32768.0) },
            kind => Frame::Other { kind, data: d },
        }
    }

    /// The frame's type byte (0x50 time, …, 0x59 quaternion).
    pub fn kind(&self) -> u8 {
        match self {
            Frame::Time { .. } => 0x50,
            Frame::Acceleration { .. } => 0x51,
            Frame::AngularVelocity { .. } => 0x52,
            Frame::Angle { .. } => 0x53,
            Frame::Quaternion { .. } => 0x59,
            Frame::Other { kind, .. } => *kind,
        }
    }

    /// The 11 bytes of this frame, as a sensor sends them (the emulator's side). Values are
    /// rounded to the nearest count and saturate at the int16 range.
    pub fn encode(&self) -> [u8; FRAME_LEN] {
        let count = |x: f64, full_scale: f64| (x / full_scale * 32768.0).round().clamp(-32768.0, 32767.0) as i16;
        let mut d = [0u8; 8];
        let mut put = |i: usize, v: i16| d[2 * i..2 * i + 2].copy_from_slice(&v.to_le_bytes());
        let kind = match *self {
            Frame::Time { year, month, day, hour, minute, second, millisecond } => {
                let ms = millisecond.to_le_bytes();
                d = [year, month, day, hour, minute, second, ms[0], ms[1]];
                0x50
            }
            Frame::Acceleration { g, temperature_c } => {
                (0..3).for_each(|i| put(i, count(g[i], ACCEL_FULL_SCALE_G)));
                put(3, (temperature_c * 100.0).round().clamp(-32768.0, 32767.0) as i16);
                0x51
            }
            Frame::AngularVelocity { deg_per_s, extra } => {
                (0..3).for_each(|i| put(i, count(deg_per_s[i], GYRO_FULL_SCALE_DEG_PER_S)));
                put(3, extra);
                0x52
            }
            Frame::Angle { deg, extra } => {
                (0..3).for_each(|i| put(i, count(deg[i], ANGLE_FULL_SCALE_DEG)));
                put(3, extra);
                0x53
            }
            Frame::Quaternion { wxyz } => {
                (0..4).for_each(|i| put(i, count(wxyz[i], 1.0)));
                0x59
            }
            Frame::Other { kind, data } => {
                d = data;
                kind
            }
        };
        let mut out = [0u8; FRAME_LEN];
        out[0] = HEADER;
        out[1] = kind;
        out[2..10].copy_from_slice(&d);
        out[10] = checksum(&out[..10]);
        out
    }
}

/// A streaming frame parser. Bytes go in as they arrive, in pieces of any size; frames come
/// out. On a bad sum it slides one byte and searches for the next header, so a corrupted or
/// truncated frame costs only itself.
#[derive(Clone, Debug, Default)]
pub struct Parser {
    buf: Vec<u8>,
    /// Frames dropped for a bad sum.
    pub bad_sums: u64,
    /// Bytes skipped while looking for a header.
    pub skipped: u64,
}

impl Parser {
    pub fn new() -> Parser {
        Parser::default()
    }

    /// Feed bytes; every complete, valid frame is passed to `out` in stream order.
    pub fn push(&mut self, bytes: &[u8], mut out: impl FnMut(Frame)) {
        self.buf.extend_from_slice(bytes);
        let mut start = 0;
        while self.buf.len() - start >= FRAME_LEN {
            let b = &self.buf[start..];
            if b[0] != HEADER {
                start += 1;
                self.skipped += 1;
                continue;
            }
            if checksum(&b[..10]) != b[10] {
                // Slide one byte: the real frame may start inside this one.
                start += 1;
                self.bad_sums += 1;
                continue;
            }
            let mut d = [0u8; 8];
            d.copy_from_slice(&b[2..10]);
            out(Frame::decode(b[1], d));
            start += FRAME_LEN;
        }
        self.buf.drain(..start);
    }

    /// Convenience for tests and tools: every frame in `bytes`.
    pub fn frames(&mut self, bytes: &[u8]) -> Vec<Frame> {
        let mut v = Vec::new();
        self.push(bytes, |f| v.push(f));
        v
    }
}

/// Registers of the configuration commands.
pub mod register {
    pub const SAVE: u8 = 0x00;
    pub const CALIBRATE: u8 = 0x01;
    /// Which frame types the sensor outputs (RSW), one bit per type.
    pub const CONTENT: u8 = 0x02;
    pub const RATE: u8 = 0x03;
    pub const BAUD: u8 = 0x04;
    /// Writing 0xB588 here unlocks the other registers for about 10 s.
    pub const UNLOCK: u8 = 0x69;
    /// Writing a register number here asks for that register and the next three.
    pub const READ: u8 = 0x27;
}

/// A 5-byte command `FF AA reg lo hi`.
pub fn command(register: u8, value: u16) -> [u8; 5] {
    let [lo, hi] = value.to_le_bytes();
    [0xFF, 0xAA, register, lo, hi]
}

pub fn unlock() -> [u8; 5] {
    command(register::UNLOCK, 0xB588)
}

pub fn save() -> [u8; 5] {
    command(register::SAVE, 0x0000)
}

/// The output rates the sensors offer, in Hz, with their RATE codes.
pub const RATES: [(f64, u16); 10] =
    [(0.2, 1), (0.5, 2), (1.0, 3), (2.0, 4), (5.0, 5), (10.0, 6), (20.0, 7), (50.0, 8), (100.0, 9), (200.0, 11)];

/// The baud rates the sensors offer, with their BAUD codes; 9600 is the factory setting.
pub const BAUDS: [(u32, u16); 9] =
    [(4800, 1), (9600, 2), (19200, 3), (38400, 4), (57600, 5), (115_200, 6), (230_400, 7), (460_800, 8), (921_600, 9)];

/// The RATE code for an output rate in Hz, for the rates the sensors offer.
pub fn rate_code(hz: f64) -> Option<u16> {
    RATES.iter().find(|(r, _)| (r - hz).abs() < 1e-9).map(|(_, c)| *c)
}

/// The rate in Hz of a RATE code.
pub fn rate_of_code(code: u16) -> Option<f64> {
    RATES.iter().find(|(_, c)| *c == code).map(|(r, _)| *r)
}

/// The BAUD code for a baud rate.
pub fn baud_code(baud: u32) -> Option<u16> {
    BAUDS.iter().find(|(b, _)| *b == baud).map(|(_, c)| *c)
}

/// The baud rate of a BAUD code.
pub fn baud_of_code(code: u16) -> Option<u32> {
    BAUDS.iter().find(|(_, c)| *c == code).map(|(b, _)| *b)
}

/// The command that asks for four registers from `first`: the sensor answers with a frame
/// of type [`REGISTER_REPLY`], their four values as int16.
pub fn read_command(first: u8) -> [u8; 5] {
    command(register::READ, u16::from(first))
}

/// The frame type of the answer to [`read_command`].
pub const REGISTER_REPLY: u8 = 0x5F;

/// What each frame type carries, as the manual names it.
pub fn frame_name(kind: u8) -> &'static str {
    match kind {
        0x50 => "time",
        0x51 => "acceleration",
        0x52 => "angular velocity",
        0x53 => "angle",
        0x54 => "magnetic field",
        0x55 => "port status",
        0x56 => "pressure and altitude",
        0x57 => "GPS position",
        0x58 => "GPS ground speed",
        0x59 => "quaternion",
        0x5A => "GPS accuracy",
        0x5F => "register values",
        _ => "an unknown frame",
    }
}

/// The CONTENT bit of a frame type (0x50 → bit 0, …, 0x59 → bit 9).
pub fn content_bit(kind: u8) -> Option<u16> {
    (0x50..=0x5A).contains(&kind).then(|| 1 << (kind - 0x50))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    /// A frame with a correct sum from its type and data.
    fn raw(kind: u8, d: [u8; 8]) -> [u8; 11] {
        let mut f = [0u8; 11];
        f[0] = HEADER;
        f[1] = kind;
        f[2..10].copy_from_slice(&d);
        f[10] = checksum(&f[..10]);
        f
    }

    #[test]
    fn decodes_every_packet_type_to_known_values() {
        let mut p = Parser::new();
        // Angle: roll 0x2000 = 8192 counts = 45°, pitch −8192 = −45°, yaw 0x4000 = 90°.
        let angle = raw(0x53, [0x00, 0x20, 0x00, 0xE0, 0x00, 0x40, 0x05, 0x00]);
        assert_eq!(p.frames(&angle), [Frame::Angle { deg: [45.0, -45.0, 90.0], extra: 5 }]);
        // Acceleration: 2048 counts = 1 g on z; 2500 = 25.00 °C.
        let acc = raw(0x51, [0, 0, 0, 0, 0x00, 0x08, 0xC4, 0x09]);
        assert_eq!(p.frames(&acc), [Frame::Acceleration { g: [0.0, 0.0, 1.0], temperature_c: 25.0 }]);
        // Angular velocity: 16384 counts = 1000 °/s on x, −32768 = −2000 °/s on z.
        let gyro = raw(0x52, [0x00, 0x40, 0, 0, 0x00, 0x80, 0x34, 0x12]);
        assert_eq!(p.frames(&gyro), [Frame::AngularVelocity { deg_per_s: [1000.0, 0.0, -2000.0], extra: 0x1234 }]);
        // Quaternion: w = 0.5 (16384), x = −0.5, y = 0, z = 32767/32768.
        let quat = raw(0x59, [0x00, 0x40, 0x00, 0xC0, 0, 0, 0xFF, 0x7F]);
        let [f] = p.frames(&quat)[..] else { panic!("one frame") };
        let Frame::Quaternion { wxyz } = f else { panic!("{f:?}") };
        assert_eq!(&wxyz[..3], &[0.5, -0.5, 0.0]);
        assert_relative_eq!(wxyz[3], 32767.0 / 32768.0);
        // Time: 26-12-13 07:45:30.250.
        let time = raw(0x50, [26, 12, 13, 7, 45, 30, 250, 0]);
        assert_eq!(
            p.frames(&time),
            [Frame::Time { year: 26, month: 12, day: 13, hour: 7, minute: 45, second: 30, millisecond: 250 }]
        );
        let mag = raw(0x54, [1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!(p.frames(&mag), [Frame::Other { kind: 0x54, data: [1, 2, 3, 4, 5, 6, 7, 8] }]);
        assert_eq!((p.bad_sums, p.skipped), (0, 0));
    }

    #[test]
    fn frames_split_across_reads_are_reassembled() {
        let f = Frame::Angle { deg: [10.0, -20.0, 30.0], extra: 0 }.encode();
        let mut p = Parser::new();
        let mut got = Vec::new();
        for chunk in f.iter().chain(f.iter()).collect::<Vec<_>>().chunks(3) {
            let bytes: Vec<u8> = chunk.iter().map(|b| **b).collect();
            p.push(&bytes, |fr| got.push(fr));
        }
        assert_eq!(got.len(), 2);
    }

    #[test]
    fn bad_sum_costs_only_its_frame() {
        let good = Frame::Angle { deg: [1.0, 2.0, 3.0], extra: 0 }.encode();
        let mut bad = good;
        bad[4] ^= 0x10;
        let stream = [good, bad, good].concat();
        let mut p = Parser::new();
        assert_eq!(p.frames(&stream).len(), 2);
        assert!(p.bad_sums >= 1);
    }

    #[test]
    fn truncated_frame_then_good_one() {
        let good = Frame::Angle { deg: [1.0, 2.0, 3.0], extra: 0 }.encode();
        let stream = [&good[..6], &good[..], &good[..]].concat();
        let frames = Parser::new().frames(&stream);
        assert_eq!(frames.len(), 2);
    }

    #[test]
    fn commands_have_the_documented_bytes() {
        assert_eq!(unlock(), [0xFF, 0xAA, 0x69, 0x88, 0xB5]);
        assert_eq!(save(), [0xFF, 0xAA, 0x00, 0x00, 0x00]);
        assert_eq!(command(register::RATE, rate_code(50.0).unwrap()), [0xFF, 0xAA, 0x03, 0x08, 0x00]);
        assert_eq!(baud_code(115_200), Some(6));
        assert_eq!(rate_code(200.0), Some(11));
        assert_eq!(rate_code(123.0), None);
        assert_eq!(content_bit(0x53), Some(0b1000));
        assert_eq!(content_bit(0x59), Some(1 << 9));
    }

    /// Frames the property tests embed in garbage.
    fn frame() -> impl Strategy<Value = Frame> {
        let angle = prop::array::uniform3(-179.0..179.0f64);
        prop_oneof![
            (angle.clone(), any::<i16>()).prop_map(|(deg, extra)| Frame::Angle { deg, extra }),
            (prop::array::uniform3(-15.0..15.0f64), -100.0..100.0f64)
                .prop_map(|(g, t)| Frame::Acceleration { g, temperature_c: t }),
            (prop::array::uniform3(-1999.0..1999.0f64), any::<i16>())
                .prop_map(|(deg_per_s, extra)| Frame::AngularVelocity { deg_per_s, extra }),
            prop::array::uniform4(-0.99..0.99f64).prop_map(|wxyz| Frame::Quaternion { wxyz }),
        ]
    }

    proptest! {
        /// Encoding then decoding returns the value to within one count.
        #[test]
        fn encode_decode_round_trip(f in frame()) {
            let got = Parser::new().frames(&f.encode());
            prop_assert_eq!(got.len(), 1);
            let (a, b) = (format!("{f:?}"), format!("{:?}", got[0]));
            prop_assert_eq!(a.split('{').next(), b.split('{').next());
            prop_assert_eq!(got[0].encode(), f.encode());
        }

        /// Garbage and frames with bad sums between good frames, fed in pieces of any size:
        /// every good frame comes out, in order. (Noise here holds no stray 0x55 past a bad
        /// frame's own header; with one, a false frame passes the 8-bit sum one time in 256, a
        /// limit of the protocol itself. Truncated frames are the unit tests' job for the
        /// same reason.)
        #[test]
        fn every_valid_frame_survives_a_dirty_stream(
            frames in prop::collection::vec(frame(), 1..20),
            noise in prop::collection::vec((prop::collection::vec(0u8..0x55, 0..12), 1u8..=255, any::<bool>()), 20),
            chunk in 1usize..40,
        ) {
            let mut stream = Vec::new();
            for (f, (garbage, delta, corrupt)) in frames.iter().zip(&noise) {
                stream.extend_from_slice(garbage);
                let mut bad = f.encode();
                bad[10] = bad[10].wrapping_add(*delta);
                if *corrupt && !bad[1..].contains(&HEADER) {
                    stream.extend_from_slice(&bad);
                }
                stream.extend_from_slice(&f.encode());
            }
            let mut p = Parser::new();
            let mut got = Vec::new();
            for piece in stream.chunks(chunk) {
                p.push(piece, |fr| got.push(fr.encode()));
            }
            let want: Vec<[u8; 11]> = frames.iter().map(Frame::encode).collect();
            prop_assert_eq!(got, want);
        }
    }
}
