//! A recorded Motive take, as Motive's CSV export of rigid bodies writes it (export format
//! 1.2x, Rotation Type Quaternion, Coordinate Space Global): its one reader, for
//! `softtrack truth`, and its one writer, for the emulated Motive.
//!
//! The export is a line of `key,value` pairs, a blank line, then header rows, each labelled
//! in its first or second cell: `Type` (`Rigid Body`, `Marker`, ...), `Name`, `ID`, on newer
//! Motives `Parent`, then an unlabelled row naming each column's quantity (`Rotation`,
//! `Position`, `Mean Marker Error`), and `Frame,Time (Seconds),X,Y,Z,W,...` naming its
//! component. Then one row per frame: the take's frame index, its time from the take's
//! start, and the cells, empty where a body was not tracked. Columns are found by these
//! headers, never by place: exports differ in which assets, markers, quality columns and
//! time codes they carry.

use std::collections::VecDeque;
use std::io::Write;
use std::path::Path;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::mocap::{Frame, Up};

/// A take: its frames (each body's pose in the kinematics' z-up world, `at` the frame's time
/// from the take's start), its rate, and the Motive frame number of its first frame, if the
/// export says.
#[derive(Clone, Debug)]
pub struct Take {
    pub frames: VecDeque<Frame>,
    pub rate_hz: f64,
    pub start_frame: Option<i64>,
}

#[derive(Debug, thiserror::Error)]
#[error("{path}{}: {what}", line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct TakeError {
    pub path: String,
    pub line: Option<u64>,
    pub what: String,
}

/// Where one body's columns are: orientation x, y, z, w and position x, y, z.
struct Columns {
    rotation: [usize; 4],
    position: Option<[usize; 3]>,
}

/// Read the take at `path`, with the bodies named `bodies` (in that order in each frame),
/// turned from Motive's world (`up`) to the kinematics'.
pub fn read(path: &Path, bodies: &[String], up: Up) -> Result<Take, TakeError> {
    let shown = path.display().to_string();
    let err = |line: Option<u64>, what: String| TakeError { path: shown.clone(), line, what };
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_path(path)
        .map_err(|e| err(None, format!("cannot read it: {e}")))?;
    let mut records = reader.records();
    let mut next = |what: &str| -> Result<csv::StringRecord, TakeError> {
        match records.next() {
            Some(Ok(r)) => Ok(r),
            Some(Err(e)) => Err(err(e.position().map(|p| p.line()), format!("not CSV: {e}"))),
            None => Err(err(None, format!("ends before {what}: not a Motive CSV export"))),
        }
    };
    let first = next("its header")?;
    let meta: Vec<(&str, &str)> =
        first.iter().collect::<Vec<_>>().chunks(2).map(|p| (p[0], *p.get(1).unwrap_or(&""))).collect();
    let get = |key: &str| meta.iter().find(|(k, _)| k.trim() == key).map(|(_, v)| v.trim());
    let at_line = |r: &csv::StringRecord| r.position().map(|p| p.line());
    let version = get("Format Version").ok_or_else(|| {
        err(Some(1), "has no `Format Version`: not a Motive CSV export (File > Export Tracking Data > CSV)".into())
    })?;
    if !version.starts_with("1.2") {
        return Err(err(Some(1), format!("is Motive CSV format {version}; softtrack reads formats 1.2 to 1.25")));
    }
    match get("Rotation Type") {
        Some("Quaternion") | None => {}
        Some(other) => {
            return Err(err(
                Some(1),
                format!("has Rotation Type {other}: export the take with Rotation Type Quaternion"),
            ));
        }
    }
    match get("Coordinate Space") {
        Some("Global") | None => {}
        Some(other) => {
            return Err(err(Some(1), format!("has Coordinate Space {other}: export the take in Global coordinates")));
        }
    }
    let metres = match get("Length Units") {
        Some("Meters") | None => 1.0,
        Some("Centimeters") => 1e-2,
        Some("Millimeters") => 1e-3,
        Some(other) => {
            return Err(err(
                Some(1),
                format!("has Length Units {other}: softtrack reads Meters, Centimeters or Millimeters"),
            ));
        }
    };
    let rate_hz = get("Export Frame Rate")
        .or(get("Capture Frame Rate"))
        .and_then(|r| r.parse::<f64>().ok())
        .filter(|r| r.is_finite() && *r > 0.0)
        .ok_or_else(|| err(Some(1), "has no valid `Export Frame Rate`".into()))?;
    let start_frame = get("Capture Start Frame").and_then(|f| f.parse::<i64>().ok());

    // Header rows, up to the one that starts with `Frame`.
    let mut labelled: Vec<(String, csv::StringRecord)> = Vec::new();
    let mut quantity: Option<csv::StringRecord> = None;
    let components = loop {
        let r = next("its `Frame,Time (Seconds),...` row")?;
        let cell = |i: usize| r.get(i).unwrap_or("").trim();
        if cell(0) == "Frame" {
            break r;
        }
        if r.iter().all(|c| c.trim().is_empty()) {
            continue;
        }
        match [cell(0), cell(1)] {
            ["", ""] => quantity = Some(r),
            ["", label] | [label, _] => labelled.push((label.to_string(), r)),
        }
    };
    let row = |label: &str| labelled.iter().find(|(l, _)| l == label).map(|(_, r)| r);
    let (Some(types), Some(names), Some(quantity)) = (row("Type"), row("Name"), quantity.as_ref()) else {
        return Err(err(
            at_line(&components),
            "lacks the `Type`, `Name` and quantity rows above it: export with Header Information on".into(),
        ));
    };
    let time_column = (0..components.len())
        .find(|&i| components.get(i).is_some_and(|c| c.trim() == "Time (Seconds)"))
        .ok_or_else(|| err(at_line(&components), "has no `Time (Seconds)` column".into()))?;
    let column = |name: &str, what: &str, axis: &str| {
        (0..components.len()).find(|&i| {
            let is = |r: &csv::StringRecord, v: &str| r.get(i).is_some_and(|c| c.trim() == v);
            is(types, "Rigid Body") && is(names, name) && is(quantity, what) && is(&components, axis)
        })
    };
    let mut columns = Vec::with_capacity(bodies.len());
    for name in bodies {
        let rotation = ["X", "Y", "Z", "W"].map(|a| column(name, "Rotation", a));
        let [Some(x), Some(y), Some(z), Some(w)] = rotation else {
            let mut known: Vec<&str> = (0..names.len())
                .filter(|&i| types.get(i).is_some_and(|t| t.trim() == "Rigid Body"))
                .filter_map(|i| names.get(i).map(str::trim))
                .collect();
            known.dedup();
            return Err(err(
                None,
                if known.iter().any(|k| k == name) {
                    format!(
                        "rigid body {name:?} has no Rotation X, Y, Z, W columns: export with Rotation Type Quaternion"
                    )
                } else {
                    format!(
                        "has no rigid body named {name:?}; its rigid bodies are {known:?} (export with Rigid Bodies on)"
                    )
                },
            ));
        };
        let position = match ["X", "Y", "Z"].map(|a| column(name, "Position", a)) {
            [Some(x), Some(y), Some(z)] => Some([x, y, z]),
            _ => None,
        };
        columns.push(Columns { rotation: [x, y, z, w], position });
    }

    let to_z_up = up.to_z_up();
    let mut frames: VecDeque<Frame> = VecDeque::new();
    for r in records {
        let r = r.map_err(|e| err(e.position().map(|p| p.line()), format!("not CSV: {e}")))?;
        let line = at_line(&r);
        if r.iter().all(|c| c.trim().is_empty()) {
            continue;
        }
        let number = |i: usize, what: &str| -> Result<Option<f64>, TakeError> {
            let cell = r.get(i).unwrap_or("").trim();
            if cell.is_empty() {
                return Ok(None);
            }
            cell.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .map(Some)
                .ok_or_else(|| err(line, format!("column {} ({what}): {cell:?} is not a number", i + 1)))
        };
        let index = r.get(0).unwrap_or("").trim();
        let index: i32 =
            index.parse().map_err(|_| err(line, format!("column 1 (Frame): {index:?} is not a frame number")))?;
        let at = number(time_column, "Time (Seconds)")?
            .ok_or_else(|| err(line, "has no time in its `Time (Seconds)` column".into()))?;
        if frames.back().is_some_and(|f| f.at >= at) {
            return Err(err(line, format!("goes back in time, to {at} s: a take's frames are in time order")));
        }
        let mut orientations = Vec::with_capacity(columns.len());
        let mut positions = Vec::with_capacity(columns.len());
        for (c, name) in columns.iter().zip(bodies) {
            let q = c.rotation.map(|i| number(i, &format!("{name} Rotation")));
            let q = match q {
                [Ok(Some(x)), Ok(Some(y)), Ok(Some(z)), Ok(Some(w))] => {
                    let q = Quaternion::new(w, x, y, z);
                    if q.norm() < 0.5 {
                        return Err(err(line, format!("{name}'s rotation is not a unit quaternion")));
                    }
                    Some(to_z_up * UnitQuaternion::from_quaternion(q))
                }
                [a, b, c, d] => {
                    for x in [a, b, c, d] {
                        x?;
                    }
                    None
                }
            };
            let p = match c.position {
                Some(p) => match p.map(|i| number(i, &format!("{name} Position"))) {
                    [Ok(Some(x)), Ok(Some(y)), Ok(Some(z))] => Some(to_z_up * (Vector3::new(x, y, z) * metres)),
                    [a, b, c] => {
                        for x in [a, b, c] {
                            x?;
                        }
                        None
                    }
                },
                None => None,
            };
            // A body Motive did not track has empty cells: no pose at all.
            positions.push(p.filter(|_| q.is_some()));
            orientations.push(q);
        }
        frames.push_back(Frame { at, number: index, orientations, positions });
    }
    if frames.len() < 2 {
        return Err(err(None, "has fewer than two frames".into()));
    }
    Ok(Take { frames, rate_hz, start_frame })
}

/// Writes a take as Motive exports it: what the emulated Motive records, frame by frame
/// (so that a take cut short by a kill still reads).
pub struct TakeWriter {
    out: std::io::BufWriter<std::fs::File>,
    bodies: usize,
    rate_hz: f64,
}

/// One body in one frame: tracked (position in m, orientation x, y, z, w) or not.
pub type TakePose = Option<([f64; 3], [f64; 4])>;

impl TakeWriter {
    /// Start a take at `path` of `bodies` (id, name) at `rate_hz`, its first frame Motive's
    /// frame `start_frame`, in Motive's own world (as streamed).
    pub fn create(path: &Path, bodies: &[(i32, String)], rate_hz: f64, start_frame: i64) -> std::io::Result<Self> {
        let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(
            out,
            "Format Version,1.23,Take Name,softtrack emulate,Take Notes,,Capture Frame Rate,{rate_hz:.6},\
             Export Frame Rate,{rate_hz:.6},Capture Start Frame,{start_frame},Rotation Type,Quaternion,\
             Length Units,Meters,Coordinate Space,Global"
        )?;
        writeln!(out)?;
        let row = |label: &str, cell: &dyn Fn(&(i32, String)) -> String| {
            let mut line = format!(",{label}");
            for b in bodies {
                for _ in 0..8 {
                    line.push(',');
                    line.push_str(&cell(b));
                }
            }
            line
        };
        writeln!(out, "{}", row("Type", &|_| "Rigid Body".into()))?;
        writeln!(out, "{}", row("Name", &|(_, name)| name.clone()))?;
        writeln!(out, "{}", row("ID", &|(id, _)| id.to_string()))?;
        let mut quantity = String::from(",");
        let mut components = String::from("Frame,Time (Seconds)");
        for _ in bodies {
            quantity.push_str(",Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error");
            components.push_str(",X,Y,Z,W,X,Y,Z,");
        }
        writeln!(out, "{quantity}")?;
        writeln!(out, "{components}")?;
        out.flush()?;
        Ok(TakeWriter { out, bodies: bodies.len(), rate_hz })
    }

    /// The take's frame `index` (from 0), each body's pose in the order of `create`.
    pub fn frame(&mut self, index: u64, poses: &[TakePose]) -> std::io::Result<()> {
        assert_eq!(poses.len(), self.bodies, "one pose per body of the take");
        write!(self.out, "{index},{:.6}", index as f64 / self.rate_hz)?;
        for pose in poses {
            match pose {
                Some(([x, y, z], [qx, qy, qz, qw])) => {
                    write!(self.out, ",{qx:.6},{qy:.6},{qz:.6},{qw:.6},{x:.6},{y:.6},{z:.6},0.000150")?
                }
                None => write!(self.out, ",,,,,,,,")?,
            }
        }
        writeln!(self.out)?;
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(name: &str, text: &str) -> std::path::PathBuf {
        let path = std::env::temp_dir().join(format!("softtrack-take-{}-{name}.csv", std::process::id()));
        std::fs::write(&path, text).unwrap();
        path
    }

    /// A take as Motive 3 exports it, with a marker, a time code and a Parent row.
    const MOTIVE_3: &str = "Format Version,1.25,Take Name,Take 2026-12-01 10.00.00 AM,Take Notes,,Capture Frame Rate,120.000000,Export Frame Rate,120.000000,Capture Start Time,2026-12-01 10.00.00.000 AM,Capture Start Frame,4567,Total Frames in Take,3,Total Exported Frames,3,Rotation Type,Quaternion,Length Units,Millimeters,Coordinate Space,Global

,Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Marker,Marker,Marker
,Name,arm,arm,arm,arm,arm,arm,arm,arm,arm:Marker1,arm:Marker1,arm:Marker1
,ID,1,1,1,1,1,1,1,1,\"2A:1\",\"2A:1\",\"2A:1\"
,Parent,,,,,,,,,arm,arm,arm
,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,Position,Position,Position
Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,X,Y,Z
0,0.000000,0.000000,0.000000,0.000000,1.000000,100.0,200.0,300.0,0.0002,1,2,3
1,0.008333,,,,,,,,,1,2,3
2,0.016667,0.000000,0.707107,0.000000,0.707107,100.0,200.0,300.0,0.0002,1,2,3
";

    #[test]
    fn a_motive_3_export_reads_by_its_headers_with_occlusions_and_units() {
        let path = write("motive3", MOTIVE_3);
        let take = read(&path, &["arm".into()], Up::Z).unwrap();
        assert_eq!((take.rate_hz, take.start_frame, take.frames.len()), (120.0, Some(4567), 3));
        let f = &take.frames;
        assert_eq!(f[0].positions[0], Some(Vector3::new(0.1, 0.2, 0.3)));
        assert!(f[1].orientations[0].is_none() && f[1].positions[0].is_none());
        assert!((f[2].orientations[0].unwrap().angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-5);
        assert_eq!((f[2].at, f[2].number), (0.016667, 2));
        // Y up: the same pose turned into the z-up world.
        let y = read(&path, &["arm".into()], Up::Y).unwrap();
        assert!((y.frames[0].positions[0].unwrap() - Vector3::new(0.1, -0.3, 0.2)).norm() < 1e-12);
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn a_take_without_the_body_names_the_ones_it_has() {
        let path = write("nobody", MOTIVE_3);
        let e = read(&path, &["torso".into()], Up::Y).unwrap_err().to_string();
        assert!(
            e.ends_with(
                ": has no rigid body named \"torso\"; its rigid bodies are [\"arm\"] (export with Rigid Bodies on)"
            ),
            "{e}"
        );
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn euler_angles_and_a_bad_cell_are_refused_with_the_line() {
        let path = write("euler", &MOTIVE_3.replace("Rotation Type,Quaternion", "Rotation Type,XYZ"));
        let e = read(&path, &["arm".into()], Up::Y).unwrap_err().to_string();
        assert!(e.ends_with(":1: has Rotation Type XYZ: export the take with Rotation Type Quaternion"), "{e}");
        let path2 = write("cell", &MOTIVE_3.replace("0.707107,100.0", "0.707107,abc"));
        let e = read(&path2, &["arm".into()], Up::Y).unwrap_err().to_string();
        assert!(e.ends_with(":11: column 7 (arm Position): \"abc\" is not a number"), "{e}");
        std::fs::remove_file(path).unwrap();
        std::fs::remove_file(path2).unwrap();
    }

    #[test]
    fn what_the_writer_writes_the_reader_reads() {
        let path = std::env::temp_dir().join(format!("softtrack-take-{}-written.csv", std::process::id()));
        let mut w = TakeWriter::create(&path, &[(3, "torso".into()), (4, "upper_arm".into())], 120.0, 77).unwrap();
        let q = [0.0, 0.0, 0.6, 0.8];
        w.frame(0, &[Some(([0.0, 1.0, 0.0], q)), None]).unwrap();
        w.frame(1, &[Some(([0.0, 1.0, 0.0], q)), Some(([0.5, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]))]).unwrap();
        drop(w);
        let take = read(&path, &["upper_arm".into(), "torso".into()], Up::Z).unwrap();
        assert_eq!((take.start_frame, take.frames.len()), (Some(77), 2));
        assert!(take.frames[0].orientations[0].is_none());
        assert_eq!(take.frames[1].positions[0], Some(Vector3::new(0.5, 1.0, 0.0)));
        let t = take.frames[0].orientations[1].unwrap();
        assert!((t.quaternion().coords - nalgebra::Vector4::new(0.0, 0.0, 0.6, 0.8)).norm() < 1e-9);
        assert_eq!(take.frames[1].at, 0.008333);
        std::fs::remove_file(path).unwrap();
    }
}
