//! Reading one IMU over a serial link: bytes in, the next orientation out, or a fault that
//! says why there is none. These are the sensor-side checks of the safety supervisor: no
//! valid frame in time, a stream that stops changing, a link that errors or closes.

use std::io::Read;
use std::time::{Duration, Instant};

use nalgebra::{Quaternion, UnitQuaternion};

use crate::witmotion::{Frame, Parser};

/// Why no sample came.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ImuFault {
    #[error("no valid IMU frame for {0:?}")]
    Silent(Duration),
    #[error("IMU values have not changed for {0} frames")]
    Frozen(u32),
    #[error("IMU link closed (zero-byte read)")]
    Closed,
    #[error("IMU link error: {0}")]
    Link(String),
    #[error("IMU quaternion is not a rotation (norm {0:.3})")]
    Implausible(f64),
}

/// One orientation reading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    /// When its last byte arrived, on the host's monotonic clock.
    pub at: Instant,
    pub orientation: UnitQuaternion<f64>,
    /// Newer frames had arrived: this many older ones were skipped.
    pub missed: u32,
}

/// Limits of the checks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuLimits {
    /// Longest wait for a valid quaternion frame.
    pub silence: Duration,
    /// Identical consecutive quaternion frames tolerated. A real IMU at rest still flickers
    /// in its last bits; a stream of exact repeats is a frozen sensor or firmware.
    pub max_repeats: u32,
}

pub struct ImuReader<R: Read> {
    link: R,
    parser: Parser,
    buf: [u8; 512],
    last: Option<[u8; 11]>,
    repeats: u32,
    pending: Vec<Frame>,
    limits: ImuLimits,
}

impl<R: Read> ImuReader<R> {
    /// `link` should return from `read` within a short timeout (a serial port opened with
    /// one); each timeout is a chance to check the silence limit.
    pub fn new(link: R, limits: ImuLimits) -> Self {
        ImuReader { link, parser: Parser::new(), buf: [0; 512], last: None, repeats: 0, pending: Vec::new(), limits }
    }

    pub fn parser(&self) -> &Parser {
        &self.parser
    }

    /// Block until the next quaternion frame, or a fault.
    pub fn next_sample(&mut self) -> Result<ImuSample, ImuFault> {
        let start = Instant::now();
        loop {
            // Of the quaternions already here only the newest is current: a host that fell
            // behind skips the others, and says how many.
            let quaternions: Vec<[f64; 4]> = self
                .pending
                .drain(..)
                .filter_map(|f| if let Frame::Quaternion { wxyz } = f { Some(wxyz) } else { None })
                .collect();
            if let Some((&newest, stale)) = quaternions.split_last() {
                let mut sample = self.accept(newest)?;
                sample.missed = stale.len() as u32;
                return Ok(sample);
            }
            if start.elapsed() > self.limits.silence {
                return Err(ImuFault::Silent(start.elapsed()));
            }
            match self.link.read(&mut self.buf) {
                Ok(0) => return Err(ImuFault::Closed),
                Ok(n) => {
                    let pending = &mut self.pending;
                    self.parser.push(&self.buf[..n], |f| pending.push(f));
                }
                Err(e) if crate::nothing_yet(&e) => {}
                Err(e) => return Err(ImuFault::Link(e.to_string())),
            }
        }
    }

    /// Drop whatever the sensor sent before now: frames that queued up while the host was
    /// busy (bringing up a board, say) are not the arm as it is. Reads until a read finds
    /// nothing, for at most `limit`.
    pub fn skip_backlog(&mut self, limit: Duration) -> Result<(), ImuFault> {
        let start = Instant::now();
        self.pending.clear();
        while start.elapsed() < limit {
            match self.link.read(&mut self.buf) {
                Ok(0) => return Err(ImuFault::Closed),
                Ok(_) => {}
                Err(e) if crate::nothing_yet(&e) => {
                    break;
                }
                Err(e) => return Err(ImuFault::Link(e.to_string())),
            }
        }
        // A frame cut in two by the last read must not join the next read's bytes.
        self.parser = Parser::new();
        Ok(())
    }

    fn accept(&mut self, wxyz: [f64; 4]) -> Result<ImuSample, ImuFault> {
        let raw = Frame::Quaternion { wxyz }.encode();
        if self.last == Some(raw) {
            self.repeats += 1;
            if self.repeats > self.limits.max_repeats {
                return Err(ImuFault::Frozen(self.repeats));
            }
        } else {
            self.repeats = 0;
            self.last = Some(raw);
        }
        let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
        // Four int16 components: a valid reading has norm 1 within a few counts.
        let norm = q.norm();
        if !(0.98..=1.02).contains(&norm) {
            return Err(ImuFault::Implausible(norm));
        }
        Ok(ImuSample { at: Instant::now(), orientation: UnitQuaternion::from_quaternion(q), missed: 0 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emulator::{Fate, Faults, Rig, corrupted};
    use crate::witmotion::Parser;
    use std::collections::VecDeque;
    use std::io::ErrorKind;

    /// A link that hands out prepared reads, then times out or closes.
    struct Script {
        reads: VecDeque<std::io::Result<Vec<u8>>>,
        then_close: bool,
    }

    impl Read for Script {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            match self.reads.pop_front() {
                Some(Ok(b)) => {
                    buf[..b.len()].copy_from_slice(&b);
                    Ok(b.len())
                }
                Some(Err(e)) => Err(e),
                None if self.then_close => Ok(0),
                None => {
                    std::thread::sleep(Duration::from_millis(1));
                    Err(ErrorKind::TimedOut.into())
                }
            }
        }
    }

    // Generous, so that a loaded CI machine never looks like a silent sensor.
    const LIMITS: ImuLimits = ImuLimits { silence: Duration::from_millis(200), max_repeats: 3 };

    /// An emulated stream of `n` frames of a moving arm, with `faults` applied.
    fn stream(n: u64, faults: Faults) -> Vec<u8> {
        let rig = Rig::facing(0.3);
        let mut out = Vec::new();
        for k in 0..n {
            let t = k as f64 * 0.01;
            let theta = if faults.frozen(t) { [0.2, 0.2] } else { [0.2 + 0.01 * k as f64, 0.2] };
            let frame = rig.frames(theta)[0];
            match faults.fate(k, t) {
                Fate::Send => out.extend_from_slice(&frame.encode()),
                Fate::Corrupt => out.extend_from_slice(&corrupted(&frame)),
                Fate::Drop | Fate::Stall | Fate::Disconnect => {}
            }
        }
        out
    }

    fn reader(bytes: Vec<u8>, then_close: bool) -> ImuReader<Script> {
        // Feed in 7-byte pieces, as a serial port would.
        let reads = bytes.chunks(7).map(|c| Ok(c.to_vec())).collect();
        ImuReader::new(Script { reads, then_close }, LIMITS)
    }

    #[test]
    fn clean_stream_gives_every_frame() {
        let mut r = reader(stream(20, Faults::default()), false);
        for _ in 0..20 {
            r.next_sample().unwrap();
        }
        assert!(matches!(r.next_sample(), Err(ImuFault::Silent(_))));
    }

    #[test]
    fn dropped_and_corrupted_frames_cost_only_themselves() {
        let faults = Faults { drop_every: Some(4), corrupt_every: Some(7), ..Faults::default() };
        let mut r = reader(stream(28, faults), false);
        let mut got = 0;
        while r.next_sample().is_ok() {
            got += 1;
        }
        // 28 frames, 7 dropped (every 4th), 3 of the rest corrupted (7th, 14th, 21st; the 28th
        // is dropped).
        assert_eq!(got, 28 - 7 - 3);
        // Each corrupted frame fails at least once (more if a slide meets another 0x55).
        assert!(r.parser().bad_sums >= 3);
    }

    #[test]
    fn a_stall_is_reported_as_silence() {
        let mut r = reader(stream(50, Faults { stall_after_s: Some(0.1), ..Faults::default() }), false);
        let results: Vec<_> = std::iter::from_fn(|| Some(r.next_sample())).take(11).collect();
        assert!(results[..10].iter().all(Result::is_ok));
        assert!(matches!(results[10], Err(ImuFault::Silent(_))));
    }

    #[test]
    fn a_frozen_sensor_is_caught() {
        let mut r = reader(stream(30, Faults { freeze_after_s: Some(0.05), ..Faults::default() }), false);
        let err = std::iter::from_fn(|| Some(r.next_sample())).find_map(Result::err).unwrap();
        assert_eq!(err, ImuFault::Frozen(LIMITS.max_repeats + 1));
    }

    #[test]
    fn a_closed_link_and_a_link_error_are_faults() {
        let mut r = reader(stream(2, Faults::default()), true);
        r.next_sample().unwrap();
        r.next_sample().unwrap();
        assert_eq!(r.next_sample(), Err(ImuFault::Closed));
        let mut r = ImuReader::new(
            Script { reads: VecDeque::from([Err(std::io::Error::from_raw_os_error(5))]), then_close: false },
            LIMITS,
        );
        assert!(matches!(r.next_sample(), Err(ImuFault::Link(m)) if m.contains("error 5")));
    }

    #[test]
    fn a_late_reader_skips_to_the_newest_frame_and_counts_the_rest() {
        let bytes = stream(5, Faults::default());
        let mut r = ImuReader::new(Script { reads: VecDeque::from([Ok(bytes.clone())]), then_close: false }, LIMITS);
        let s = r.next_sample().unwrap();
        assert_eq!(s.missed, 4);
        let newest = Parser::new().frames(&bytes).pop().unwrap();
        let Frame::Quaternion { wxyz } = newest else { panic!() };
        // The reading is normalised; the frames it skipped differ by about 5e-3 in w.
        assert!((s.orientation.w - wxyz[0]).abs() < 1e-4);
    }

    #[test]
    fn a_quaternion_that_is_not_a_rotation_is_implausible() {
        let bad = Frame::Quaternion { wxyz: [0.5, 0.0, 0.0, 0.0] }.encode().to_vec();
        let mut r = reader(bad, false);
        assert!(matches!(r.next_sample(), Err(ImuFault::Implausible(n)) if (n - 0.5).abs() < 1e-3));
    }
}
