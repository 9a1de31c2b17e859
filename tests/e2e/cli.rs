//! CLI behaviour and config errors as case files: tests/cmd/<case>.toml runs the binary in
//! tests/cmd/inputs/ and compares stdout, stderr and the exit code exactly.

use crate::util::root;

#[test]
fn cli_cases() {
    let cases = root().join("tests/cmd/*.toml");
    trycmd::TestCases::new().case(cases.to_str().expect("utf-8 path"));
}
