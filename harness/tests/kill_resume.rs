//! A demo generation killed mid-way and started again with the same command finishes with the
//! same bytes as an uninterrupted run.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn command(out: &Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_harness"));
    cmd.args([
        "demos",
        "--style",
        "teleop",
        "--objects",
        "eggplant,lego",
        "--per-object",
        "4",
        "--episodes-per-file",
        "2",
        "--seed",
        "9",
        "--threads",
        "1",
        "--out",
    ])
    .arg(out)
    .stdout(std::process::Stdio::null())
    .stderr(std::process::Stdio::null());
    cmd
}

#[test]
fn a_killed_generation_resumes_to_the_bytes_of_an_uninterrupted_one() {
    let tmp = tempfile::tempdir().expect("dir");
    let straight = tmp.path().join("straight");
    assert!(command(&straight).status().expect("run").success());

    let killed = tmp.path().join("killed");
    let mut child = command(&killed).spawn().expect("spawn");
    let first_file = killed.join("data/chunk-000/file-000.parquet");
    let deadline = Instant::now() + Duration::from_secs(120);
    while !first_file.exists() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().expect("kill");
    child.wait().expect("wait");
    assert!(first_file.exists(), "the first data file appeared before the kill");
    assert!(!killed.join("meta/info.json").exists(), "a killed run does not look complete");

    assert!(command(&killed).status().expect("resume").success());
    e2e::assert_same_tree(&straight, &killed);
}
