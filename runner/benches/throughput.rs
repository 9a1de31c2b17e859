//! Speed, measured (never asserted in a test):
//! - `joint_steps`: the session loop (read, supervise, GPI, write) on the plant, no logging,
//!   in joint-steps per second, for the shoulder and for robots of 1, 2 and 16 joints;
//! - `plugin_steps`: the same steps on the built-in plant and on the example plugin, both
//!   behind `dyn Backend`, to price the C ABI;
//! - `q1_to_q8`: the 60 end-point trials end to end, MCAP logs and tables included;
//! - `paper_protocol`: experiments/paper.toml's 110 trials end to end, the same way, with
//!   the journal, the plots and the report page;
//! - `processes`: whole `softtrack` processes, as a user starts them, timed from outside
//!   (process start, config, run folder, trials, syncs, tables, plots): `q8`, one small run
//!   (8 trials), where the fixed cost of a run shows; `q1_to_q8`, q1..q8 as eight `softtrack
//!   run` processes one after the other with full logs, as a user reproduces the end-point
//!   table; `python_peer_q1_to_q8`, runner/benches/python_peer.py doing the same work, each
//!   round right after softtrack's eight, with the median ratio of the rounds printed after
//!   the group. (In this file rather than its own: each bench binary is another fat-LTO link in CI.)

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use criterion::{BatchSize, Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use rayon::prelude::*;
use softtrack::experiment::config;
use softtrack::records::provenance::Provenance;
use softtrack::running::run::{self, RunOptions};
use softtrack::trial::session::{JointCycle, Observer, run_trial};
use softtrack_api::{Backend, Command, Sample};
use softtrack_plant::{Plant, PlantParams};

fn experiments() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments")
}

/// Struck out of the session: trials that do nothing but the loop.
struct Null;

impl Observer for Null {
    fn cycle(&mut self, _: f64, _: &[JointCycle]) {}
    fn event(&mut self, _: f64, _: &str, _: &str) {}
}

/// An experiment of `n` made-up joints (`j01`, `j02`, ...) on the linear plant, each with
/// AB/AD's model and gains and a quintic move, for a loop of any width.
fn joints_file(n: usize) -> std::path::PathBuf {
    let mut text = String::from(
        "name = \"wide\"\nseed = 1\nrepetitions = 1\n[trial]\nrate_hz = 100.0\nduration_s = 1000.0\n\
         steady_state_window = { start_s = 999.0 }\n[backend]\nkind = \"plant\"\npreset = \"linear\"\n",
    );
    for j in 1..=n {
        text += &format!(
            "[joints.j{j:02}]\ngamma0 = 0.0005725\ngamma1 = 0.05725\ngamma2 = 0.044\nmin_rad = 0.1745\nmax_rad = 1.3963\n\
             pwm_min = 0.0\npwm_max = 100.0\ninitial_rad = 0.2\nabort_margin_rad = 0.05\n\
             controller = {{ kind = \"gpi\", xi = 0.9, wn_rad_per_s = 6.1 }}\n\
             trajectory = {{ kind = \"quintic\", target_rad = {:.3}, move_s = 20.0 }}\n",
            0.3 + 0.05 * (j % 10) as f64
        );
    }
    let path = std::env::temp_dir().join(format!("softtrack-bench-{n}-joints-{}.toml", std::process::id()));
    std::fs::write(&path, text).unwrap();
    path
}

/// The session loop itself (`run_trial`: read, supervise, control, write) on the plant, for
/// 100 000 cycles, in driven joint-steps per second: the paper's q1 (one joint driven of the
/// shoulder's two) and q5 (both) on each preset, and robots of 1, 2 and 16 joints.
fn joint_steps(c: &mut Criterion) {
    let long = ["trial.duration_s=1000", "trial.steady_state_window.start_s=999"].map(String::from);
    let mut cases = Vec::new();
    for (file, label) in [("q1.toml", "shoulder_1_driven"), ("q5.toml", "shoulder_2_driven")] {
        for preset in ["linear", "mannequin"] {
            let mut sets = long.to_vec();
            sets.push(format!("backend.preset={preset}"));
            cases.push((format!("{label}_{preset}"), config::load(&experiments().join(file), &sets).unwrap()));
        }
    }
    for n in [1, 2, 16] {
        let path = joints_file(n);
        cases.push((format!("linear_{n}_joints"), config::load(&path, &[]).unwrap()));
        let _ = std::fs::remove_file(path);
    }
    let mut group = c.benchmark_group("joint_steps");
    for (name, plan) in &cases {
        let case = &plan.cases[0];
        let config::BackendPlan::Plant { params, .. } = &case.backend else { panic!("{name} runs on the plant") };
        group.throughput(Throughput::Elements(case.steps * case.joints.len() as u64));
        group.bench_function(name.as_str(), |b| {
            b.iter(|| {
                let mut plant = Plant::new(PlantParams::clone(params), &case.robot, case.period_s);
                run_trial(case, &mut plant, 1, &mut Null)
            })
        });
    }
    group.finish();
}

/// `STEPS` control steps of `case` on any backend, through the Backend trait.
fn steps(backend: &mut dyn Backend, case: &config::Case, n: u64) -> f64 {
    backend.reset(&case.initial_rad, 1).unwrap();
    let mut ctrl: Vec<_> = case.joints.iter().map(|j| j.controller).collect();
    let mut cmd = Command::safe(case.robot.len());
    let mut s = Sample::new(case.robot.len());
    for _ in 0..n {
        backend.read(&mut s).unwrap();
        for (j, c) in case.joints.iter().zip(&mut ctrl) {
            cmd.pwm_percent[j.index] = c.update(s.time_s, j.trajectory.at(s.time_s), s.joints[j.index].angle).u;
        }
        backend.write(&cmd).unwrap();
    }
    s.joints[0].angle
}

/// The built-in plant against the same plant in the example plugin, both behind
/// `dyn Backend`: what crossing the C ABI costs per step.
fn plugin_steps(c: &mut Criterion) {
    const STEPS: u64 = 100_000;
    let deps = std::env::current_exe().unwrap().parent().unwrap().to_path_buf();
    let lib =
        deps.join(format!("{}softtrack_example_plugin{}", std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX));
    let plan = config::load(&experiments().join("q5.toml"), &[]).unwrap();
    let case = &plan.cases[0];
    let config::BackendPlan::Plant { params, .. } = &case.backend else { panic!("q5 runs on the plant") };
    let library = softtrack_plugin::Library::load(&lib).unwrap();
    let mut group = c.benchmark_group("plugin_steps");
    group.throughput(Throughput::Elements(2 * STEPS));
    group.bench_function("builtin_plant_dyn", |b| {
        let mut plant = Plant::new(PlantParams::clone(params), &case.robot, case.period_s);
        b.iter(|| steps(&mut plant, case, STEPS))
    });
    group.bench_function("example_plugin", |b| {
        let mut plugin = library.create(case.period_s, &case.robot, "").unwrap();
        b.iter(|| steps(&mut plugin, case, STEPS))
    });
    group.finish();
}

/// q1..q8 with their logs in each encoding: `cdr` (the default, the ROS 2 profile) and `json`.
fn q1_to_q8(c: &mut Criterion) {
    for (encoding, name) in [("cdr", "q1_to_q8_60_trials_with_mcap"), ("json", "q1_to_q8_60_trials_with_json_mcap")] {
        let sets = [format!("trial.log_encoding={encoding}")];
        let plans: Vec<_> =
            (1..=8).map(|i| config::load(&experiments().join(format!("q{i}.toml")), &sets).unwrap()).collect();
        let out = std::env::temp_dir().join(format!("softtrack-bench-{}", std::process::id()));
        let opts = RunOptions::new(&out);
        let provenance = Provenance::now();
        let mut group = c.benchmark_group("end_to_end");
        group.sample_size(10);
        group.throughput(Throughput::Elements(60));
        group.bench_function(name, |b| {
            b.iter_batched(
                // Keep the disk from filling over the iterations, outside the timing, and
                // give each iteration its plans (a run uses its plan up).
                || {
                    let _ = std::fs::remove_dir_all(&out);
                    plans.clone()
                },
                // The eight files at once, as one protocol run would take them: every trial is
                // independent, so the two cores stay busy to the end instead of idling on each
                // file's last odd trial.
                |plans| {
                    plans.into_par_iter().for_each(|p| {
                        run::run(p, &opts, &provenance).unwrap();
                    })
                },
                criterion::BatchSize::PerIteration,
            )
        });
        let _ = std::fs::remove_dir_all(&out);
        group.finish();
    }
}

/// One run of `plan` into a fresh folder per iteration, end to end: MCAP logs, journal,
/// tables, plots and the report page, every file synced.
fn whole_run(c: &mut Criterion, name: &str, plan: &config::Plan) {
    let out = std::env::temp_dir().join(format!("softtrack-bench-{name}-{}", std::process::id()));
    let opts = RunOptions::new(&out);
    let provenance = Provenance::now();
    let mut group = c.benchmark_group("end_to_end");
    group.sample_size(10);
    group.throughput(Throughput::Elements(plan.trials()));
    group.bench_function(name, |b| {
        b.iter_batched(
            || {
                let _ = std::fs::remove_dir_all(&out);
                plan.clone()
            },
            |plan| run::run(plan, &opts, &provenance).unwrap(),
            criterion::BatchSize::PerIteration,
        )
    });
    let _ = std::fs::remove_dir_all(&out);
    group.finish();
}

/// experiments/paper.toml, the paper's 110 trials.
fn paper_protocol(c: &mut Criterion) {
    let plan = config::load(&experiments().join("paper.toml"), &[]).unwrap();
    whole_run(c, "paper_protocol_110_trials_with_mcap_tables_and_plots", &plan);
}

/// q1 as a sweep of 3000 short trials of 2 s: what an overnight batch of short trials costs
/// in syncs (once a log, the journal and the folder per trial; now once a group).
fn short_trials(c: &mut Criterion) {
    let sets = ["repetitions=3000", "trial.duration_s=2", "trial.steady_state_window.start_s=1"].map(String::from);
    let plan = config::load(&experiments().join("q1.toml"), &sets).unwrap();
    whole_run(c, "q1_3000_trials_of_2_s", &plan);
}

/// One 30 s two-joint trial (q5), end to end as `whole_run`, with its log's chunks in each
/// compression: what `trial.log_compression` costs (log_size has the bytes).
fn log_compression(c: &mut Criterion) {
    for compression in ["zstd", "lz4", "none"] {
        let sets = ["repetitions=1".to_string(), format!("trial.log_compression={compression}")];
        let plan = config::load(&experiments().join("q5.toml"), &sets).unwrap();
        whole_run(c, &format!("q5_one_trial_log_{compression}"), &plan);
    }
}

/// The chunks of that trial's log compressed by each codec, on their own: LZ4 as the mcap
/// crate's writer drives it (the records written one by one into an LZ4 frame whose content
/// checksum, XXH32, the lz4 crate turns on), the same without the checksum, LZ4 over the
/// whole chunk at once without it (what softtrack's writer does, records/mcap_writer.rs), and
/// zstd at level 1 (its `log_compression = "zstd"`). Prints each one's bytes; the chunks are
/// the uncompressed log's.
fn chunk_codecs(c: &mut Criterion) {
    use std::io::Write;
    let sets = ["repetitions=1", "trial.log_compression=none"].map(String::from);
    let plan = config::load(&experiments().join("q5.toml"), &sets).unwrap();
    let out = std::env::temp_dir().join(format!("softtrack-bench-codecs-{}", std::process::id()));
    let run = run::run(plan, &RunOptions::new(&out), &Provenance::now()).unwrap();
    let log = std::fs::read(run.run_dir.join("trials/q5-001.mcap")).unwrap();
    let _ = std::fs::remove_dir_all(&out);
    // Each chunk's records, each record's bytes apart (opcode, length, body).
    let data: Vec<Vec<u8>> = mcap::read::LinearReader::new(&log)
        .unwrap()
        .filter_map(|r| match r.unwrap() {
            mcap::records::Record::Chunk { data, .. } => Some(data.into_owned()),
            _ => None,
        })
        .collect();
    let chunks: Vec<Vec<&[u8]>> = data
        .iter()
        .map(|chunk| {
            let (mut records, mut rest) = (Vec::new(), chunk.as_slice());
            while !rest.is_empty() {
                let n = 9 + u64::from_le_bytes(rest[1..9].try_into().unwrap()) as usize;
                records.push(&rest[..n]);
                rest = &rest[n..];
            }
            records
        })
        .collect();
    let raw: usize = chunks.iter().flatten().map(|r| r.len()).sum();
    let lz4 = |checksum: bool, whole: bool| {
        let mut total = 0;
        for records in &chunks {
            let mut encoder = lz4::EncoderBuilder::new()
                .block_checksum(lz4::liblz4::BlockChecksum::NoBlockChecksum)
                .checksum(if checksum {
                    lz4::liblz4::ContentChecksum::ChecksumEnabled
                } else {
                    lz4::liblz4::ContentChecksum::NoChecksum
                })
                .build(Vec::with_capacity(64 << 10))
                .unwrap();
            if whole {
                encoder.write_all(&records.concat()).unwrap();
            } else {
                for r in records {
                    encoder.write_all(r).unwrap();
                }
            }
            total += encoder.finish().0.len();
        }
        total
    };
    let zstd1 =
        || chunks.iter().map(|records| zstd::bulk::compress(&records.concat(), 1).unwrap().len()).sum::<usize>();
    println!(
        "chunk_codecs: {} chunks, {raw} bytes uncompressed; lz4 per record with checksum {} bytes, without {}, \
         whole chunk without {}; zstd 1 {}",
        chunks.len(),
        lz4(true, false),
        lz4(false, false),
        lz4(false, true),
        zstd1()
    );
    let mut group = c.benchmark_group("chunk_codecs");
    group.throughput(Throughput::Bytes(raw as u64));
    group.bench_function("lz4_per_record_with_checksum", |b| b.iter(|| lz4(true, false)));
    group.bench_function("lz4_per_record", |b| b.iter(|| lz4(false, false)));
    group.bench_function("lz4_whole_chunk", |b| b.iter(|| lz4(false, true)));
    group.bench_function("zstd_1_whole_chunk", |b| b.iter(zstd1));
    group.finish();
}

/// Run `softtrack run <experiment> --quiet` into `results`.
fn run_process(experiment: &str, results: &Path) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_softtrack"))
        .current_dir(experiments().join(".."))
        .args(["run", "--quiet", "--results"])
        .arg(results)
        .arg(format!("experiments/{experiment}"))
        .output()
        .expect("softtrack runs");
    assert!(out.status.success(), "{experiment}: {}", String::from_utf8_lossy(&out.stderr));
}

fn processes(c: &mut Criterion) {
    let results = std::env::temp_dir().join(format!("softtrack-bench-processes-{}", std::process::id()));
    let mut group = c.benchmark_group("processes");
    group.sample_size(20);
    // The results of the iteration before are removed outside the timing.
    let empty = || {
        let _ = std::fs::remove_dir_all(&results);
    };
    group.bench_function("q8", |b| {
        b.iter_batched(empty, |()| run_process("q8.toml", &results), BatchSize::PerIteration)
    });
    group.sample_size(10);
    group.bench_function("q1_to_q8", |b| {
        b.iter_batched(
            empty,
            |()| {
                for q in 1..=8 {
                    run_process(&format!("q{q}.toml"), &results);
                }
            },
            BatchSize::PerIteration,
        )
    });
    // The same eight experiments by runner/benches/python_peer.py, one process, side by side:
    // the peer's time varies far more from minute to minute than softtrack's (7.6 to 13.8 s
    // in six rounds, one day), so two benches minutes apart would give a ratio that is the
    // hour's as much as the programs'. Each round runs softtrack's eight processes, then the
    // peer; the bench's time is the peer's, and each round's ratio is kept.
    let mut ratios = Vec::new();
    match peer_python() {
        Ok(python) => {
            group.sampling_mode(SamplingMode::Flat);
            group.bench_function("python_peer_q1_to_q8", |b| {
                b.iter_custom(|iters| {
                    let mut peer_total = Duration::ZERO;
                    for _ in 0..iters {
                        empty();
                        let start = Instant::now();
                        for q in 1..=8 {
                            run_process(&format!("q{q}.toml"), &results);
                        }
                        let softtrack = start.elapsed();
                        empty();
                        let start = Instant::now();
                        run_peer(&python, &results);
                        let peer = start.elapsed();
                        ratios.push(peer.as_secs_f64() / softtrack.as_secs_f64());
                        peer_total += peer;
                    }
                    peer_total
                })
            });
        }
        Err(why) => println!("processes/python_peer_q1_to_q8: not run: {why}"),
    }
    group.finish();
    if !ratios.is_empty() {
        ratios.sort_by(f64::total_cmp);
        println!(
            "processes/python_peer_q1_to_q8: the peer took {:.1}x softtrack's q1..q8 (median of {} rounds, each the two side by side; {:.1}x to {:.1}x)",
            ratios[ratios.len() / 2],
            ratios.len(),
            ratios[0],
            ratios[ratios.len() - 1]
        );
    }
    let _ = std::fs::remove_dir_all(&results);
}

/// runner/benches/python_peer.py over q1..q8 into `results`.
fn run_peer(python: &Path, results: &Path) {
    let files: Vec<String> = (1..=8).map(|q| format!("experiments/q{q}.toml")).collect();
    let out = std::process::Command::new(python)
        .current_dir(experiments().join(".."))
        .arg("runner/benches/python_peer.py")
        .arg(results)
        .args(&files)
        .output()
        .expect("python runs");
    assert!(out.status.success(), "python_peer.py: {}", String::from_utf8_lossy(&out.stderr));
}

/// A Python with the official MCAP writer for ROS 2: `SOFTTRACK_PEER_PYTHON`, else the
/// virtual environment .ci/run makes (target/ros2-venv).
fn peer_python() -> Result<PathBuf, String> {
    let python = std::env::var_os("SOFTTRACK_PEER_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| experiments().join("../target/ros2-venv/bin/python"));
    let check = std::process::Command::new(&python).args(["-c", "import mcap_ros2.writer"]).output();
    match check {
        Ok(out) if out.status.success() => Ok(python),
        Ok(out) => Err(format!("{} has no mcap_ros2: {}", python.display(), String::from_utf8_lossy(&out.stderr))),
        Err(e) => {
            Err(format!("{}: {e} (set SOFTTRACK_PEER_PYTHON to a Python with mcap-ros2-support)", python.display()))
        }
    }
}

criterion_group!(
    benches,
    joint_steps,
    plugin_steps,
    q1_to_q8,
    paper_protocol,
    short_trials,
    log_compression,
    chunk_codecs,
    processes
);
criterion_main!(benches);
