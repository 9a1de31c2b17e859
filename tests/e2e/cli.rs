//! CLI behaviour and config errors as case files: tests/cmd/<case>.toml runs the binary in
//! tests/cmd/inputs/ and compares stdout, stderr and the exit code exactly.

use crate::util::root;

#[test]
fn cli_cases() {
    // plugin-abi1-three-joints names a plugin built for ABI 1, which is built here, in the
    // place its experiment names relative to itself.
    let plugins = root().join("target/tmp/cmd");
    std::fs::create_dir_all(&plugins).unwrap();
    crate::plugin::abi1_plugin(&plugins).expect("the case plugin-abi1-three-joints needs a C compiler");
    let cases = root().join("tests/cmd/*.toml");
    trycmd::TestCases::new().case(cases.to_str().expect("utf-8 path"));
}
