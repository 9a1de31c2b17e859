//! summary.parquet: the rows of summary.csv, typed, for every case of any run; summary.csv
//! itself lists no more cases than summary.md does ([`Summary::lists_every_case`]). pandas
//! (`read_parquet`), polars, DuckDB, Arrow and MATLAB (`parquetread`) read it without options.
//!
//! Its columns are summary.csv's, in its order: `case`, `joint`, `row` (the repetition from 1,
//! or `mean` or `sd`), `status` and `seed` (both null in a mean or SD row), then the metrics,
//! as doubles. A cell empty in summary.csv is null here, and each double is the f64 the run
//! computed. The rows are written in groups of [`ROW_GROUP`], so that a sweep of 10⁵ cases
//! holds one group at a time, and compressed with zstd.

use std::io::Write;
use std::sync::Arc;

use parquet::basic::{Compression, LogicalType, Repetition, Type as Physical, ZstdLevel};
use parquet::data_type::{ByteArray, ByteArrayType, DoubleType, Int64Type};
use parquet::errors::ParquetError;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::Type;

use crate::analysis::report::{Row, RowOf, Summary};
use crate::trial::identity::CaseInfo;

/// Rows a group holds.
const ROW_GROUP: usize = 8192;

/// Write summary.parquet of `summary` (whose run's cases are `infos`, in plan order) to `w`.
pub(crate) fn write<W: Write + Send>(summary: &Summary, infos: &[CaseInfo], w: W) -> std::io::Result<()> {
    let names = summary.columns();
    let props = properties().map_err(std::io::Error::other)?;
    let mut file = SerializedFileWriter::new(w, Arc::new(schema(names).map_err(std::io::Error::other)?), props)
        .map_err(std::io::Error::other)?;
    // The rows are made here (every trial read back from the journal, every case's summary
    // made again) while the group before is encoded and compressed on a thread of its own:
    // one after the other, the two took about as long each. Two groups take turns, so that
    // no more than two are ever held.
    let (to_write, written) = std::sync::mpsc::sync_channel::<Group>(0);
    // Room for both, so that handing a group back never waits.
    let (to_fill, emptied) = std::sync::mpsc::sync_channel::<Group>(2);
    to_fill.send(Group::new(names.len())).expect("the channel has room");
    std::thread::scope(|scope| {
        let writer = scope.spawn(move || -> Result<(), ParquetError> {
            for mut group in written {
                group.write(&mut file)?;
                // Not wanted any more once the last group is sent.
                let _ = to_fill.send(group);
            }
            file.close().map(drop)
        });
        let mut group = Group::new(names.len());
        // The writer hangs up only on an error, which joining it gives.
        let stopped = || std::io::Error::other("summary.parquet's writer stopped");
        let made = summary.each_row(infos, true, std::io::Error::other, |row| {
            group.push(row);
            if group.rows == ROW_GROUP {
                let next = emptied.recv().map_err(|_| stopped())?;
                to_write.send(std::mem::replace(&mut group, next)).map_err(|_| stopped())?;
            }
            Ok(())
        });
        if made.is_ok() && group.rows > 0 {
            let _ = to_write.send(group);
        }
        drop((to_write, emptied));
        let closed = writer.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        // The writer's error first: it is why the rows' side stopped, if it did.
        closed.map_err(std::io::Error::other)?;
        made
    })
}

fn schema(names: &[&str]) -> Result<Type, ParquetError> {
    let text = |name: &str, repetition| {
        Type::primitive_type_builder(name, Physical::BYTE_ARRAY)
            .with_repetition(repetition)
            .with_logical_type(Some(LogicalType::String))
            .build()
    };
    let mut fields = vec![
        text("case", Repetition::REQUIRED)?,
        text("joint", Repetition::OPTIONAL)?,
        text("row", Repetition::REQUIRED)?,
        text("status", Repetition::OPTIONAL)?,
        // A seed is a u64: stored as its bits, read as unsigned.
        Type::primitive_type_builder("seed", Physical::INT64)
            .with_repetition(Repetition::OPTIONAL)
            .with_logical_type(Some(LogicalType::Integer(parquet::basic::IntType { bit_width: 64, is_signed: false })))
            .build()?,
    ];
    for name in names {
        fields
            .push(Type::primitive_type_builder(name, Physical::DOUBLE).with_repetition(Repetition::OPTIONAL).build()?);
    }
    Type::group_type_builder("summary").with_fields(fields.into_iter().map(Arc::new).collect()).build()
}

/// zstd, and each column's values in a dictionary (the default): a case of one trial has the
/// same mean as its trial and an SD of 0, which the dictionary holds once. On a sweep of
/// 2000 such cases the file was a fifth larger without it.
fn properties() -> Result<Arc<WriterProperties>, ParquetError> {
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3)?))
        .set_max_row_group_row_count(Some(ROW_GROUP));
    Ok(Arc::new(props.build()))
}

/// A group's rows as columns: each optional column's values where they are, and its
/// definition levels (1 where a row has a value, 0 where it is null).
struct Group {
    rows: usize,
    case: Vec<ByteArray>,
    joint: (Vec<ByteArray>, Vec<i16>),
    row: Vec<ByteArray>,
    status: (Vec<ByteArray>, Vec<i16>),
    seed: (Vec<i64>, Vec<i16>),
    metrics: Vec<(Vec<f64>, Vec<i16>)>,
    words: Words,
}

/// The few texts of the `row` and `status` columns, each made once and shared by its rows.
#[derive(Default)]
struct Words(Vec<ByteArray>);

impl Words {
    fn get(&mut self, word: &str) -> ByteArray {
        if let Some(b) = self.0.iter().find(|b| b.data() == word.as_bytes()) {
            return b.clone();
        }
        let b = ByteArray::from(word);
        self.0.push(b.clone());
        b
    }
}

impl Group {
    fn new(metrics: usize) -> Group {
        fn optional<T>() -> (Vec<T>, Vec<i16>) {
            (Vec::with_capacity(ROW_GROUP), Vec::with_capacity(ROW_GROUP))
        }
        Group {
            rows: 0,
            case: Vec::with_capacity(ROW_GROUP),
            joint: optional(),
            row: Vec::with_capacity(ROW_GROUP),
            status: optional(),
            seed: optional(),
            metrics: (0..metrics).map(|_| optional()).collect(),
            words: Words::default(),
        }
    }

    fn push(&mut self, r: &Row<'_>) {
        fn optional<T>(column: &mut (Vec<T>, Vec<i16>), value: Option<T>) {
            column.1.push(i16::from(value.is_some()));
            column.0.extend(value);
        }
        self.rows += 1;
        // A case's rows follow one another: they share its name's bytes, as its joints do.
        let case = match self.case.last() {
            Some(last) if last.data() == r.case.as_bytes() => last.clone(),
            _ => r.case.into(),
        };
        self.case.push(case);
        let joint = r.joint.map(|j| match self.joint.0.iter().rev().take(4).find(|b| b.data() == j.as_bytes()) {
            Some(b) => b.clone(),
            None => j.into(),
        });
        optional(&mut self.joint, joint);
        let (row, status, seed) = match r.of {
            RowOf::Trial { repetition, status, seed } => {
                (self.words.get(&repetition.to_string()), Some(self.words.get(&status.to_string())), Some(seed))
            }
            RowOf::Mean => (self.words.get("mean"), None, None),
            RowOf::Sd => (self.words.get("sd"), None, None),
        };
        // A seed is stored as its bits (the column reads them as unsigned).
        let seed = seed.map(|s| i64::from_ne_bytes(s.to_ne_bytes()));
        self.row.push(row);
        optional(&mut self.status, status);
        optional(&mut self.seed, seed);
        for (column, &x) in self.metrics.iter_mut().zip(r.values) {
            optional(column, x.is_finite().then_some(x));
        }
    }

    /// Write the rows as a row group, and empty it.
    fn write<W: Write + Send>(&mut self, file: &mut SerializedFileWriter<W>) -> Result<(), ParquetError> {
        let mut group = file.next_row_group()?;
        let mut at = 0;
        while let Some(mut column) = group.next_column()? {
            match at {
                0 => column.typed::<ByteArrayType>().write_batch(&self.case, None, None)?,
                1 => column.typed::<ByteArrayType>().write_batch(&self.joint.0, Some(&self.joint.1), None)?,
                2 => column.typed::<ByteArrayType>().write_batch(&self.row, None, None)?,
                3 => column.typed::<ByteArrayType>().write_batch(&self.status.0, Some(&self.status.1), None)?,
                4 => column.typed::<Int64Type>().write_batch(&self.seed.0, Some(&self.seed.1), None)?,
                _ => {
                    let (values, levels) = &self.metrics[at - 5];
                    column.typed::<DoubleType>().write_batch(values, Some(levels), None)?
                }
            };
            column.close()?;
            at += 1;
        }
        group.close()?;
        // Emptied in place: a new group beside the old one was twice the room.
        self.rows = 0;
        self.case.clear();
        self.row.clear();
        for levels in [&mut self.joint.1, &mut self.status.1, &mut self.seed.1] {
            levels.clear();
        }
        self.joint.0.clear();
        self.status.0.clear();
        self.seed.0.clear();
        for (values, levels) in &mut self.metrics {
            values.clear();
            levels.clear();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::report::tests::{aborted, case, completed, mixed_cases, sixty_cases, summary};
    use crate::analysis::report::{Trials, summarise};
    use crate::trial::metrics::{ByJoint, ErrorStats, JointMetrics};
    use crate::trial::supervisor::FaultKind;

    /// summary.parquet of `s`, each row as summary.csv prints its cells (read back by the
    /// parquet crate's own reader: a null is an empty cell).
    fn parquet_rows(s: &Summary, infos: &[CaseInfo]) -> Vec<String> {
        use parquet::file::reader::{FileReader, SerializedFileReader};
        use parquet::record::Field;
        let path = std::env::temp_dir().join(format!(
            "softtrack-summary-{}-{:?}.parquet",
            std::process::id(),
            std::thread::current().id()
        ));
        write(s, infos, std::fs::File::create(&path).unwrap()).unwrap();
        let reader = SerializedFileReader::new(std::fs::File::open(&path).unwrap()).unwrap();
        let rows = reader
            .get_row_iter(None)
            .unwrap()
            .map(|row| {
                let row = row.unwrap();
                let cells: Vec<String> = row
                    .get_column_iter()
                    .map(|(_, field)| match field {
                        Field::Null => String::new(),
                        Field::Str(s) => s.clone(),
                        Field::ULong(x) => x.to_string(),
                        Field::Double(x) => x.to_string(),
                        other => panic!("summary.parquet has no such field: {other:?}"),
                    })
                    .collect();
                cells.join(",")
            })
            .collect();
        std::fs::remove_file(&path).unwrap();
        rows
    }

    /// The metric cells of a row of [`completed`] with this MSE.
    fn csv_cells(mse_rad2: f64) -> String {
        let m = JointMetrics {
            samples: 50,
            measured: ErrorStats { mse_rad2, rmse_rad: mse_rad2.sqrt(), ..Default::default() },
            ..Default::default()
        };
        m.fields().iter().map(|(_, v)| v.to_string()).collect::<Vec<_>>().join(",")
    }

    #[test]
    fn summary_parquet_has_summary_csvs_rows_to_the_bit() {
        // Mixed rows: an aborted trial without metrics, a truth column in one trial only (so
        // that the other's cells are found by name), seeds above i64's range.
        let mut with_truth = completed(2, "q1", 2, 3e-6);
        let m = with_truth.metrics.get("abad").copied().unwrap();
        let truth = ErrorStats { mse_rad2: 1.0 / 3.0, rmse_rad: 0.1, ..Default::default() };
        with_truth.metrics = ByJoint::from_iter([("abad".to_string(), JointMetrics { truth: Some(truth), ..m })]);
        with_truth.seed = u64::MAX - 1;
        let s = summary(vec![
            completed(0, "q1", 0, 1e-6),
            aborted(1, "q1", 1, FaultKind::Sensor),
            with_truth,
            completed(3, "q2", 0, 5e-6),
        ]);
        let mut csv = Vec::new();
        s.write_csv(&mixed_cases(), &mut csv).unwrap();
        let csv = String::from_utf8(csv).unwrap();
        let parquet = parquet_rows(&s, &mixed_cases());
        assert_eq!(parquet, csv.lines().skip(1).collect::<Vec<_>>());
        assert!(parquet[2].starts_with("q1,abad,3,completed,18446744073709551614,"), "{}", parquet[2]);
    }

    #[test]
    fn a_large_runs_summary_parquet_has_every_case_and_trial() {
        // More cases than the text tables list; c00 did not complete, so it has a trial row
        // without a joint and mean and SD rows without values.
        let (names, infos, s) = sixty_cases();
        assert!(!s.lists_every_case());
        let rows = parquet_rows(&s, &infos);
        assert_eq!(rows.len(), 60 + 60 * 2);
        let mut cases: Vec<&str> = rows.iter().map(|r| r.split(',').next().unwrap()).collect();
        cases.dedup();
        assert_eq!(cases, names);
        assert!(rows[0].starts_with("c00,,1,aborted,7,"), "{}", rows[0]);
        assert_eq!(rows[3], format!("c01,abad,1,completed,7,{}", csv_cells(1e-6 * 30.5)));
        // 6000 cases of three rows: three groups of rows, the last one short, made on one
        // thread and written on another.
        let (infos, s) = many_cases(6000);
        let rows = parquet_rows(&s, &infos);
        assert!(rows.len() > 2 * ROW_GROUP);
        assert_eq!(rows.iter().filter(|l| l.contains(",mean,")).count(), 6000);
        assert_eq!(rows[3 * 5999], format!("c5999,abad,1,completed,7,{}", csv_cells(1e-6 * 6000.0)));
    }

    /// `n` cases of one completed trial each.
    fn many_cases(n: usize) -> (Vec<CaseInfo>, Summary) {
        let infos: Vec<CaseInfo> = (0..n).map(|i| case(&format!("c{i:04}"), 1)).collect();
        let trials = Trials::Held((0..n).map(|i| completed(i, &infos[i].name, 0, 1e-6 * (i + 1) as f64)).collect());
        let s = summarise("e", &infos, trials).unwrap();
        (infos, s)
    }

    /// A file that takes `room` bytes, then fails as a full disk does.
    struct Full {
        room: usize,
    }

    impl Write for Full {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if buf.len() > self.room {
                return Err(std::io::Error::new(std::io::ErrorKind::StorageFull, "no space left on device"));
            }
            self.room -= buf.len();
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// The writer's thread fails in the first group, a later one or the footer: the write
    /// returns its error, and neither side waits for the other for ever.
    #[test]
    fn a_file_that_cannot_be_written_is_the_error_and_nothing_hangs() {
        let (infos, s) = many_cases(6000);
        let mut whole = Vec::new();
        write(&s, &infos, &mut whole).unwrap();
        // At its start, a third and two thirds of the way through, and in its footer.
        let size = whole.len();
        for room in [0, size / 3, 2 * size / 3, size - 1] {
            let e = write(&s, &infos, Full { room }).unwrap_err();
            assert!(e.to_string().contains("no space left on device"), "room {room}: {e}");
        }
    }
}
