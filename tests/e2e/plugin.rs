//! Plugin backends through the binary: the example plugins (ABI 2) run q1 and a robot of
//! three joints, a plugin built for ABI 1 still runs q1 and q5 unchanged, and every way a
//! plugin can fail gets its message and exit code, with the results so far written.

use std::path::{Path, PathBuf};

use crate::util::{Run, TempDir, events, root, run_experiment, run_experiment_with_exit};

/// The Rust example plugin, built by cargo as a dev-dependency next to this test binary.
pub(crate) fn example_plugin() -> PathBuf {
    let deps = std::env::current_exe().unwrap().parent().unwrap().to_path_buf();
    let name = format!("{}softtrack_example_plugin{}", std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX);
    let path = deps.join(&name);
    assert!(path.exists(), "{} was not built (it is a dev-dependency of softtrack)", path.display());
    path
}

/// Compile C `source` into a plugin with the C compiler (`$CC`, else `cc`). `None`, with a
/// note, when there is none: the tests that need one then check nothing.
fn c_plugin(tmp: &TempDir, name: &str, source: &str) -> Option<PathBuf> {
    c_plugin_with(tmp, name, source, &[])
}

fn c_plugin_with(tmp: &TempDir, name: &str, source: &str, defines: &[&str]) -> Option<PathBuf> {
    compile_c_plugin(tmp.path(), name, source, defines)
}

/// Compile C `source` into the plugin `dir`/lib`name`.so; `None`, with a note, without a C
/// compiler.
pub(crate) fn compile_c_plugin(dir: &Path, name: &str, source: &str, defines: &[&str]) -> Option<PathBuf> {
    let src = dir.join(format!("{name}.c"));
    std::fs::write(&src, source).unwrap();
    let out = dir.join(format!("{}{name}{}", std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX));
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let include = root().join("backends/plugin/include");
    let status = std::process::Command::new(&cc)
        .args(["-shared", "-fPIC", "-O2", "-Wall", "-Werror", "-I"])
        .arg(&include)
        .args(defines)
        .arg(&src)
        .arg("-o")
        .arg(&out)
        .status();
    match status {
        Ok(s) if s.success() => Some(out),
        Ok(s) => panic!("{cc} failed on {name}.c: {s}"),
        Err(e) => {
            eprintln!("note: no C compiler ({cc}: {e}); skipping the C plugin {name}");
            None
        }
    }
}

/// The frozen ABI 1 build of the C example, against the frozen ABI 1 header.
pub(crate) fn abi1_plugin(dir: &Path) -> Option<PathBuf> {
    let source = std::fs::read_to_string(root().join("tests/e2e/fixtures/abi1_linear_plant.c")).unwrap();
    compile_c_plugin(dir, "abi1_linear_plant", &source, &[])
}

fn plugin_sets(path: &Path, config: &[&str]) -> Vec<String> {
    let mut sets = vec!["backend.kind=plugin".to_string(), format!("backend.path={}", path.display())];
    sets.extend(config.iter().map(|c| format!("backend.config.{c}")));
    sets
}

fn with(sets: &[String], more: &[&str]) -> Vec<String> {
    sets.iter().cloned().chain(more.iter().map(|s| s.to_string())).collect()
}

#[test]
fn the_rust_example_plugin_without_lag_gives_the_plants_tables_bit_for_bit() {
    let tmp = TempDir::new("plugin-rust");
    let plant = run_experiment("q1.toml", &["repetitions=2"], &tmp);
    let plugin = run_experiment("q1.toml", &with(&plugin_sets(&example_plugin(), &[]), &["repetitions=2"]), &tmp);
    let csv = |r: &Run| std::fs::read(r.dir.join("summary.csv")).unwrap();
    assert_eq!(csv(&plugin), csv(&plant));
    // A lagging actuator is another plant: it still tracks, with other numbers.
    let lagged = run_experiment(
        "q1.toml",
        &with(&plugin_sets(&example_plugin(), &["actuator_lag_s=0.3"]), &["repetitions=1"]),
        &tmp,
    );
    assert_eq!(lagged.summary()["cases"][0]["completed"], 1);
    assert_ne!(lagged.metric("q1", "abad", "u_mean_percent"), plant.metric("q1", "abad", "u_mean_percent"));
}

#[test]
fn the_c_example_plugin_agrees_with_the_linear_plant() {
    let tmp = TempDir::new("plugin-c");
    let source = std::fs::read_to_string(root().join("backends/example-plugin/c/linear_plant.c")).unwrap();
    let Some(lib) = c_plugin(&tmp, "linear_plant", &source) else { return };
    let plant = run_experiment("q1.toml", &["repetitions=1", "backend.preset=linear"], &tmp);
    let c = run_experiment("q1.toml", &with(&plugin_sets(&lib, &[]), &["repetitions=1"]), &tmp);
    // Runge-Kutta over 20 sub-steps against the exact zero-order hold: the same model, to
    // far below anything the tables show.
    for metric in ["mse_rad2", "rmse_rad", "max_abs_error_rad", "mean_error_rad"] {
        let (a, b) = (c.metric("q1", "abad", metric), plant.metric("q1", "abad", metric));
        assert!((a - b).abs() <= 1e-9, "{metric}: C {a} vs plant {b}");
    }
    for metric in ["u_mean_percent", "effort_pwm2_s"] {
        let (a, b) = (c.metric("q1", "abad", metric), plant.metric("q1", "abad", metric));
        assert!((a - b).abs() <= 1e-6 * b.abs(), "{metric}: C {a} vs plant {b}");
    }
}

/// A plugin built against the ABI 1 header runs the shoulder's experiments exactly as the
/// same plugin built for ABI 2 does: the host's ABI 1 path is unchanged.
#[test]
fn a_plugin_built_for_abi_1_still_runs_q1_and_q5_unchanged() {
    let tmp = TempDir::new("plugin-abi1");
    let Some(v1) = abi1_plugin(tmp.path()) else { return };
    let source = std::fs::read_to_string(root().join("backends/example-plugin/c/linear_plant.c")).unwrap();
    let Some(v2) = c_plugin(&tmp, "linear_plant", &source) else { return };
    for experiment in ["q1.toml", "q5.toml"] {
        let run = |lib: &Path| run_experiment(experiment, &with(&plugin_sets(lib, &[]), &["repetitions=1"]), &tmp);
        let (old, new) = (run(&v1), run(&v2));
        let csv = |r: &Run| std::fs::read(r.dir.join("summary.csv")).unwrap();
        assert_eq!(csv(&old), csv(&new), "{experiment}");
        assert_eq!(old.summary()["cases"][0]["completed"], 1, "{experiment}");
    }
}

/// ABI 2 carries any joints: the Rust example on the linear preset is the built-in plant bit
/// for bit on three made-up joints, and the C example agrees with it.
#[test]
fn abi_2_plugins_run_a_robot_of_three_made_up_joints() {
    let tmp = TempDir::new("plugin-gripper");
    // The gripper without its palm coupling, which is the built-in plant's, not the plugins'.
    let (header, joints) = crate::robots::gripper();
    let file = tmp.path().join("gripper.toml");
    std::fs::write(&file, format!("{header}{}", joints.iter().map(|(_, t)| t.as_str()).collect::<String>())).unwrap();
    let gripper = file.to_str().unwrap();
    let plant = run_experiment(gripper, &["repetitions=1"], &tmp);
    let rust = run_experiment(
        gripper,
        &with(&plugin_sets(&example_plugin(), &["preset=\"linear\""]), &["repetitions=1"]),
        &tmp,
    );
    let csv = |r: &Run| std::fs::read(r.dir.join("summary.csv")).unwrap();
    assert_eq!(csv(&rust), csv(&plant));
    let source = std::fs::read_to_string(root().join("backends/example-plugin/c/linear_plant.c")).unwrap();
    let Some(lib) = c_plugin(&tmp, "linear_plant", &source) else { return };
    let c = run_experiment(gripper, &with(&plugin_sets(&lib, &[]), &["repetitions=1"]), &tmp);
    let case = plant.summary()["cases"][0]["case"].as_str().unwrap().to_string();
    for joint in ["thumb", "index", "middle"] {
        let (a, b) = (c.metric(&case, joint, "rmse_rad"), plant.metric(&case, joint, "rmse_rad"));
        assert!((a - b).abs() <= 1e-9, "{joint}: C {a} vs plant {b}");
    }
}

/// A real-time plugin gets one instance for the whole run, its trials one after the other,
/// and its loop timing logged as on a rig; it is created when the run starts, not while the
/// file is checked.
#[test]
fn a_real_time_plugin_runs_its_trials_in_turn_with_loop_timing() {
    let tmp = TempDir::new("plugin-real-time");
    let source = std::fs::read_to_string(root().join("backends/example-plugin/c/linear_plant.c")).unwrap();
    let Some(lib) = c_plugin_with(&tmp, "rt_plant", &source, &["-DLINEAR_PLANT_FLAGS=ST_FLAG_REAL_TIME"]) else {
        return;
    };
    let run = run_experiment(
        "q1.toml",
        &with(&plugin_sets(&lib, &[]), &["repetitions=2", "trial.duration_s=2", "trial.steady_state_window.start_s=1"]),
        &tmp,
    );
    assert_eq!(run.summary()["cases"][0]["completed"], 2);
    for n in 1..=2 {
        let bytes = std::fs::read(run.dir.join(format!("trials/q1-{n:03}.mcap"))).unwrap();
        let loops = mcap::MessageStream::new(&bytes)
            .unwrap()
            .filter(|m| m.as_ref().unwrap().channel.topic == "/softtrack/loop")
            .count();
        assert_eq!(loops, 200, "trial {n}");
    }
}

/// A run that must be refused before anything runs, with `message` on stderr.
fn refused(tmp: &TempDir, sets: &[String], message: &str) {
    let out = crate::util::experiment_command("q1.toml", sets, tmp).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains(message), "expected {message:?} in: {stderr}");
    assert!(stderr.starts_with("error: --set backend.path=") || stderr.contains("backend.config"), "{stderr}");
}

#[test]
fn a_plugin_that_cannot_be_used_is_refused_before_anything_runs() {
    let tmp = TempDir::new("plugin-load");
    refused(&tmp, &plugin_sets(Path::new("/no/such/plugin.so"), &[]), "/no/such/plugin.so: no such file");
    let text = tmp.path().join("notes.so");
    std::fs::write(&text, "not a library\n").unwrap();
    refused(&tmp, &plugin_sets(&text, &[]), "notes.so: not a loadable library");
    if let Some(lib) = c_plugin(&tmp, "no_symbol", "int softtrack_nothing(void) { return 0; }\n") {
        refused(&tmp, &plugin_sets(&lib, &[]), "no symbol softtrack_backend_v2 (or _v1): not a softtrack plugin");
    }
    if let Some(lib) = c_plugin(&tmp, "v3", "void softtrack_backend_v3(void) {}\n") {
        refused(
            &tmp,
            &plugin_sets(&lib, &[]),
            "built for plugin ABI version 3, this softtrack speaks versions 1 and 2",
        );
    }
    // The right symbol with a vtable of another version, then one of another size.
    let header = |symbol: &str, version: &str, size: &str| {
        format!(
            "#include <stdint.h>\nstatic const uint32_t v[3] = {{ {version}, {size}, 0 }};\n\
             const void *softtrack_backend_{symbol}(void) {{ return v; }}\n"
        )
    };
    if let Some(lib) = c_plugin(&tmp, "v7", &header("v1", "7", "72")) {
        refused(
            &tmp,
            &plugin_sets(&lib, &[]),
            "built for plugin ABI version 7, this softtrack speaks versions 1 and 2",
        );
    }
    if let Some(lib) = c_plugin(&tmp, "short", &header("v1", "1", "40")) {
        refused(&tmp, &plugin_sets(&lib, &[]), "its vtable is 40 bytes, ABI version 1 has 72");
    }
    if let Some(lib) = c_plugin(&tmp, "short2", &header("v2", "2", "48")) {
        refused(&tmp, &plugin_sets(&lib, &[]), "its vtable is 48 bytes, ABI version 2 has 72");
    }
}

#[test]
fn a_plugin_that_refuses_its_config_is_an_error_at_that_key() {
    let tmp = TempDir::new("plugin-create");
    let lib = example_plugin();
    refused(
        &tmp,
        &plugin_sets(&lib, &["fail={ at = \"create\" }"]),
        "create failed (error): injected failure in create",
    );
    refused(&tmp, &plugin_sets(&lib, &["preset=\"stiff\""]), "expected \"mannequin\" or \"linear\"");
    refused(
        &tmp,
        &plugin_sets(&lib, &["fail={ at = \"create\", panic = true }"]),
        "create failed (the plugin panicked)",
    );
}

/// A run whose plugin fails in every trial: each trial is aborted with the fault on its
/// `/events`, the safe state still went through the plugin, the process exits 4 and the
/// run folder has its summary.
fn fails_in_every_trial(name: &str, fail: &str, kind: &str, message: &str) {
    let tmp = TempDir::new(&format!("plugin-{name}"));
    let trace = tmp.path().join("trace.txt");
    let config = [fail, &format!("trace=\"{}\"", trace.display())];
    let run =
        run_experiment_with_exit("q1.toml", &with(&plugin_sets(&example_plugin(), &config), &["repetitions=2"]), &tmp);
    assert_eq!(run.output.status.code(), Some(4), "{}", run.stderr());
    assert_eq!(run.summary()["cases"][0]["aborted"], 2);
    for n in 1..=2 {
        let events = events(&run.dir.join(format!("trials/q1-{n:03}.mcap")));
        assert_eq!(events.len(), 2, "{events:?}");
        assert_eq!(events[1].0, kind, "{events:?}");
        assert!(events[1].1.contains(message), "{events:?}");
    }
    // Per trial (the trials run at once; each line ends with its trial's seed): reset, the
    // injected fault, then the safe stop through the plugin, last.
    let text = std::fs::read_to_string(&trace).unwrap();
    let mut seeds: Vec<&str> = text.lines().filter_map(|l| l.strip_prefix("reset ")).collect();
    seeds.sort();
    seeds.dedup();
    assert_eq!(seeds.len(), 2, "{text}");
    for seed in seeds {
        let calls: Vec<&str> = text.lines().filter_map(|l| l.strip_suffix(&format!(" {seed}"))).collect();
        assert_eq!(calls.first(), Some(&"reset"), "{text}");
        assert!(calls[1].starts_with("fail") || calls[1].starts_with("panic"), "{text}");
        assert_eq!(calls.last(), Some(&"safe_stop"), "{text}");
    }
}

#[test]
fn a_plugin_read_error_aborts_each_trial_in_the_safe_state() {
    fails_in_every_trial("read", "fail={ at = \"read\", after = 500 }", "sensor", "injected failure in Read");
}

#[test]
fn a_plugin_write_error_aborts_each_trial_in_the_safe_state() {
    fails_in_every_trial("write", "fail={ at = \"write\", after = 500 }", "actuator", "injected failure in Write");
}

#[test]
fn a_plugin_that_panics_aborts_each_trial_and_the_host_survives() {
    fails_in_every_trial(
        "panic",
        "fail={ at = \"read\", after = 500, panic = true }",
        "backend",
        "panicked: injected panic in Read",
    );
}

/// The bug: a plugin named by a bare file name beside the experiment was checked there, then
/// handed to the dynamic loader without a `/`, which searched LD_LIBRARY_PATH and loaded
/// whatever library of that name it found first.
#[test]
fn regression_a_bare_plugin_name_loads_the_file_beside_the_experiment_not_one_on_ld_library_path() {
    let tmp = TempDir::new("plugin-decoy");
    let (here, decoys) = (tmp.path().join("experiment"), tmp.path().join("decoys"));
    std::fs::create_dir_all(&here).unwrap();
    std::fs::create_dir_all(&decoys).unwrap();
    let name = format!("{}my_plugin{}", std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX);
    std::fs::copy(example_plugin(), here.join(&name)).unwrap();
    // A library of the same name and another ABI: loading it is refused with its version.
    let Some(decoy) = c_plugin(&tmp, "my_plugin", "void softtrack_backend_v3(void) {}\n") else { return };
    std::fs::rename(&decoy, decoys.join(&name)).unwrap();
    let q1 = root().join("experiments/q1.toml");
    std::fs::write(
        here.join("exp.toml"),
        format!("extends = {:?}\n[backend]\nkind = \"plugin\"\npath = {name:?}\n", q1.display().to_string()),
    )
    .unwrap();
    let check = |args: &[&str]| {
        let out = crate::util::softtrack()
            .current_dir(&here)
            .env("LD_LIBRARY_PATH", &decoys)
            .env("DYLD_LIBRARY_PATH", &decoys)
            .args(args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "softtrack {args:?}: {stderr}");
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let plan = check(&["check", "exp.toml"]);
    assert!(plan.contains(&format!("backend plugin ({name}")), "{plan}");
    // The same through --set, relative to the working directory.
    check(&["check", "exp.toml", "--set", &format!("backend.path={name}")]);
    // And a trial runs on it.
    let results = tmp.path().join("results");
    check(&["run", "exp.toml", "--quiet", "--set", "repetitions=1", "--results", results.to_str().unwrap()]);
}

/// A plugin that crashes (a segmentation fault, which no host can catch) takes the process
/// with it, as a kill -9 would; `resume` then finishes the run with the tables of one that
/// never crashed.
#[test]
fn a_plugin_that_crashes_the_host_is_resumed_to_the_uninterrupted_tables() {
    let tmp = TempDir::new("plugin-crash");
    let source = std::fs::read_to_string(root().join("backends/example-plugin/c/linear_plant.c")).unwrap();
    let crashing = source.replace(
        "    (void)seed; /* no noise, nothing to seed */",
        "    (void)seed;\n    static int resets = 0;\n    \
         if (getenv(\"SOFTTRACK_TEST_CRASH\") != NULL && ++resets == 3) { *(volatile int *)0 = 1; }",
    );
    assert_ne!(crashing, source, "the reset of linear_plant.c moved");
    let Some(lib) = c_plugin(&tmp, "crashing_plant", &crashing) else { return };
    let sets = with(&plugin_sets(&lib, &[]), &["repetitions=5"]);
    let straight = run_experiment("q1.toml", &sets, &tmp);
    let results = tmp.path().join("crashed");
    let mut run = crate::util::softtrack();
    run.arg("run").arg(root().join("experiments/q1.toml")).args(["--quiet", "--jobs", "1", "--results"]).arg(&results);
    for s in &sets {
        run.arg("--set").arg(s);
    }
    run.env("SOFTTRACK_TEST_CRASH", "1");
    let crashed = run.output().unwrap();
    use std::os::unix::process::ExitStatusExt;
    assert_eq!(crashed.status.signal(), Some(11), "{}", String::from_utf8_lossy(&crashed.stderr));
    let dir = std::fs::read_dir(results.join("q1")).unwrap().next().unwrap().unwrap().path();
    let resumed = crate::util::softtrack().args(["resume", "--quiet"]).arg(&dir).output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    assert_eq!(
        std::fs::read_to_string(dir.join("summary.json")).unwrap(),
        std::fs::read_to_string(straight.dir.join("summary.json")).unwrap()
    );
}
