//! The experiment loader on any text: an experiment file, the file it `extends`, and `--set`
//! overrides, split out of the input at NUL bytes. Loading either gives a plan or an error
//! that names a place; it never panics, and a plan it gives loads again to the same plan.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

/// One folder per fuzzing process, on a RAM disk where there is one.
fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let base = if std::path::Path::new("/dev/shm").is_dir() { PathBuf::from("/dev/shm") } else { std::env::temp_dir() };
        let d = base.join(format!("softtrack-fuzz-loader-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        // The shipped defaults, so that inputs that extend them reach validation.
        let defaults = concat!(env!("CARGO_MANIFEST_DIR"), "/../experiments/defaults.toml");
        std::fs::copy(defaults, d.join("defaults.toml")).unwrap();
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let mut parts = data.split(|&b| b == 0);
    let main = parts.next().unwrap_or_default();
    let base = parts.next().unwrap_or_default();
    let sets: Vec<String> = parts.take(8).map(|s| String::from_utf8_lossy(s).into_owned()).collect();
    let d = dir();
    std::fs::write(d.join("main.toml"), main).unwrap();
    std::fs::write(d.join("base.toml"), base).unwrap();
    let first = softtrack::experiment::config::load(&d.join("main.toml"), &sets);
    match first {
        Ok(plan) => {
            let again = softtrack::experiment::config::load(&d.join("main.toml"), &sets).expect("a plan loads twice");
            assert_eq!(format!("{:?}", plan.cases), format!("{:?}", again.cases));
        }
        Err(e) => {
            let message = e.to_string();
            assert!(!message.is_empty());
        }
    }
});
