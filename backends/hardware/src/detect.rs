//! Finding out what a WitMotion sensor sends before the rig is trusted with it: which frame
//! types, how often, and at which baud the bytes are frames at all. The backend listens
//! this way at every connect (and refuses a sensor that cannot pace the loop, saying which
//! keys fix it); `softtrack probe` uses the same listening on any port.

use std::collections::BTreeMap;
use std::io::Read;
use std::time::{Duration, Instant};

use crate::witmotion::{self, Parser};

/// How long the connect check listens: 5 frame sets of a sensor at its factory 10 Hz.
pub const LISTEN: Duration = Duration::from_millis(500);

/// How long each other baud is tried for when nothing valid came at the configured one.
pub const LISTEN_PER_BAUD: Duration = Duration::from_millis(300);

/// How long a sensor found at a baud is listened to again for its rate. [`LISTEN_PER_BAUD`]
/// holds three frames of a factory sensor's 10 Hz, and one of them late (a loaded machine, a
/// USB-serial adapter's latency timer) reads as 6.67 Hz; a second holds ten, and one late
/// still reads within a fifth of 10 Hz.
pub const LISTEN_FOR_RATE: Duration = Duration::from_secs(1);

/// The order bauds are tried in: the factory setting first, then the one softtrack sets up,
/// then the rest.
pub const BAUD_ORDER: [u32; 9] = [9600, 115_200, 19_200, 38_400, 57_600, 230_400, 460_800, 921_600, 4800];

/// What a sensor sent in one listening window.
#[derive(Clone, Debug, PartialEq)]
pub struct Heard {
    pub baud: u32,
    pub window: Duration,
    pub bytes: usize,
    /// Valid frames per type.
    pub frames: BTreeMap<u8, usize>,
    /// When the first and the last frame of each type arrived, from the window's start.
    pub arrivals: BTreeMap<u8, (Duration, Duration)>,
    pub bad_sums: u64,
}

impl Heard {
    /// Frames of `kind` per second: from the time between its first and last frame when
    /// there are three or more (a short window holds few frames of a slow sensor), else its
    /// count over the window.
    pub fn rate_hz(&self, kind: u8) -> f64 {
        let n = self.frames.get(&kind).copied().unwrap_or(0);
        match self.arrivals.get(&kind) {
            Some(&(first, last)) if n >= 3 && last > first => (n - 1) as f64 / (last - first).as_secs_f64(),
            _ => n as f64 / self.window.as_secs_f64(),
        }
    }

    /// Whether the bytes held WitMotion frames: several, and more good than damaged.
    pub fn valid(&self) -> bool {
        let good: usize = self.frames.values().sum();
        good >= 2 && good as u64 > self.bad_sums
    }

    pub fn sends_quaternions(&self) -> bool {
        self.frames.get(&0x59).copied().unwrap_or(0) > 0
    }

    /// The frame types heard, by name: "acceleration, angular velocity, angle and magnetic
    /// field".
    pub fn outputs(&self) -> String {
        let names: Vec<&str> = self
            .frames
            .keys()
            .filter(|&&k| k != witmotion::REGISTER_REPLY)
            .map(|&k| witmotion::frame_name(k))
            .collect();
        match names.split_last() {
            None => "nothing".into(),
            Some((last, [])) => (*last).into(),
            Some((last, rest)) => format!("{} and {last}", rest.join(", ")),
        }
    }

    /// The output rate: that of the most frequent frame type, rounded to the sensor's rate
    /// steps where it is near one.
    pub fn output_rate_hz(&self) -> f64 {
        let top = self.frames.keys().map(|&k| self.rate_hz(k)).fold(0.0, f64::max);
        witmotion::RATES.iter().map(|(r, _)| *r).find(|r| (top - r).abs() <= 0.2 * r).unwrap_or(top)
    }
}

/// Listen on `link` for `window`: every valid frame counted by type. `link` should return
/// from `read` within a short timeout.
pub fn listen(link: &mut impl Read, baud: u32, window: Duration) -> std::io::Result<Heard> {
    let begin = Instant::now();
    let mut parser = Parser::new();
    let mut frames = BTreeMap::new();
    let mut arrivals = BTreeMap::new();
    let mut bytes = 0;
    let mut buf = [0u8; 512];
    while begin.elapsed() < window {
        match link.read(&mut buf) {
            Ok(0) => return Err(std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "the port closed")),
            Ok(n) => {
                bytes += n;
                let at = begin.elapsed();
                parser.push(&buf[..n], |f| {
                    let kind = f.kind();
                    *frames.entry(kind).or_insert(0) += 1;
                    arrivals.entry(kind).or_insert((at, at)).1 = at;
                });
            }
            Err(e) if crate::nothing_yet(&e) => {}
            Err(e) => return Err(e),
        }
    }
    Ok(Heard { baud, window, bytes, frames, arrivals, bad_sums: parser.bad_sums })
}

/// The bits per second `outputs` frame types at `rate_hz` need on the line (11 bytes a
/// frame, 10 bits a byte).
pub fn bits_per_s(outputs: usize, rate_hz: f64) -> f64 {
    outputs as f64 * rate_hz * witmotion::FRAME_LEN as f64 * 10.0
}

/// The smallest standard baud that carries `outputs` frame types at `rate_hz` with a fifth
/// to spare.
pub fn baud_for(outputs: usize, rate_hz: f64) -> u32 {
    let need = bits_per_s(outputs, rate_hz) * 1.25;
    witmotion::BAUDS.iter().map(|(b, _)| *b).find(|&b| f64::from(b) >= need).unwrap_or(921_600)
}

/// The `imu.configure` line that has a sensor send quaternion and angle frames at
/// `rate_hz`, switching it to a baud that carries them if `baud` does not.
pub fn configure_line(table: &str, baud: u32, rate_hz: f64) -> String {
    let fits = baud_for(2, rate_hz);
    let rate = witmotion::RATES.iter().map(|(r, _)| *r).find(|&r| r >= rate_hz - 1e-9).unwrap_or(200.0);
    let switch = if f64::from(baud) >= bits_per_s(2, rate) * 1.25 {
        String::new()
    } else {
        format!(", baud = {}", fits.max(115_200))
    };
    format!("{table}.configure = {{ rate_hz = {rate}, outputs = [\"quaternion\", \"angle\"]{switch}, save = true }}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_factory_wt901_needs_a_faster_baud_for_100_hz_of_quaternions() {
        // Quaternion and angle at 100 Hz: 22 000 bit/s, more than 9600 carries.
        assert_eq!(bits_per_s(2, 100.0), 22_000.0);
        assert_eq!(baud_for(2, 100.0), 38_400);
        assert_eq!(
            configure_line("imu", 9600, 100.0),
            "imu.configure = { rate_hz = 100, outputs = [\"quaternion\", \"angle\"], baud = 115200, save = true }"
        );
        assert_eq!(
            configure_line("imu", 115_200, 100.0),
            "imu.configure = { rate_hz = 100, outputs = [\"quaternion\", \"angle\"], save = true }"
        );
    }

    /// The same factory sensor, its 10 Hz frames arriving on time but one 100 ms late, heard
    /// over the per-baud window and over [`LISTEN_FOR_RATE`].
    #[test]
    fn a_slow_sensors_rate_is_read_over_a_second_since_one_late_frame_in_three_misleads() {
        let heard = |window_ms: u64, n: usize| {
            let last = Duration::from_millis(100 * (n as u64 - 1) + 100);
            Heard {
                baud: 9600,
                window: Duration::from_millis(window_ms),
                bytes: 44 * n,
                frames: [(0x53, n)].into(),
                arrivals: [(0x53, (Duration::ZERO, last))].into(),
                bad_sums: 0,
            }
        };
        let short = heard(LISTEN_PER_BAUD.as_millis() as u64, 3);
        assert!((short.rate_hz(0x53) - 20.0 / 3.0).abs() < 1e-9);
        assert_ne!(short.output_rate_hz(), 10.0);
        let long = heard(LISTEN_FOR_RATE.as_millis() as u64, 10);
        assert_eq!(long.output_rate_hz(), 10.0);
    }

    #[test]
    fn heard_names_its_outputs_and_rate() {
        let heard = Heard {
            baud: 9600,
            window: Duration::from_millis(500),
            bytes: 220,
            frames: [(0x51, 5), (0x52, 5), (0x53, 5), (0x54, 5)].into(),
            arrivals: [0x51, 0x52, 0x53, 0x54]
                .map(|k| (k, (Duration::from_millis(20), Duration::from_millis(421))))
                .into(),
            bad_sums: 0,
        };
        assert!(heard.valid() && !heard.sends_quaternions());
        assert_eq!(heard.outputs(), "acceleration, angular velocity, angle and magnetic field");
        assert_eq!(heard.output_rate_hz(), 10.0);
    }
}
