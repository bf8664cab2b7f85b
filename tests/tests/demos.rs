//! `harness demos` as a user runs it: generate, check, resume, and open with pyarrow.

use std::path::Path;
use std::process::Command;

/// Runs the harness with `args`, returning the error's whole cause chain as text.
fn run(args: &[&str]) -> Result<(), String> {
    harness::run(std::iter::once("harness").chain(args.iter().copied())).map_err(|e| format!("{e:#}"))
}

fn generate(out: &Path, style: &str, threads: &str) {
    run(&[
        "demos",
        "--style",
        style,
        "--objects",
        "eggplant,hammer",
        "--per-object",
        "3",
        "--episodes-per-file",
        "2",
        "--seed",
        "5",
        "--threads",
        threads,
        "--out",
        out.to_str().expect("utf-8"),
    ])
    .expect("harness demos");
}

#[test]
fn demos_are_the_same_bytes_whatever_the_thread_count_and_check_passes() {
    let tmp = tempfile::tempdir().expect("dir");
    let (one, two) = (tmp.path().join("one"), tmp.path().join("two"));
    generate(&one, "teleop", "1");
    generate(&two, "teleop", "2");
    e2e::assert_same_tree(&one, &two);

    let sheet = tmp.path().join("sheet.png");
    run(&[
        "demos",
        "--check",
        one.to_str().expect("utf-8"),
        "--sheet",
        sheet.to_str().expect("utf-8"),
        "--episode",
        "4",
    ])
    .expect("check");
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&sheet).expect("sheet")));
    let info = decoder.read_info().expect("png");
    assert_eq!(
        (info.info().width, info.info().height),
        (3 * 8 * 64, 3 * 3 * 64),
        "eight frames of three views, enlarged three times"
    );
}

#[test]
fn a_human_dataset_has_no_actions_and_opens_in_pyarrow() {
    let tmp = tempfile::tempdir().expect("dir");
    let dir = tmp.path().join("human");
    generate(&dir, "human", "2");
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("meta/info.json")).expect("info")).expect("json");
    assert!(info["features"].get("action").is_none());
    assert_eq!(info["total_episodes"], 6);
    assert!(
        run(&["demos", "--check", tmp.path().to_str().expect("utf-8")])
            .expect_err("not a dataset")
            .contains("not a dataset")
    );

    let has_pyarrow = Command::new("python3").args(["-c", "import pyarrow"]).status().is_ok_and(|s| s.success());
    if !has_pyarrow {
        eprintln!("pyarrow is not installed: skipping the Python check (pip install pyarrow)");
        return;
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/check_dataset.py");
    let output = Command::new("python3").arg(script).arg(&dir).output().expect("python3");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}{}", String::from_utf8_lossy(&output.stderr));
    assert!(stdout.contains("action column: no"), "{stdout}");
}

#[test]
fn bad_demo_requests_are_refused_before_anything_is_written() {
    let tmp = tempfile::tempdir().expect("dir");
    let out = tmp.path().join("d");
    let demos = |extra: &[&str]| {
        let mut args = vec!["demos", "--style", "teleop", "--out", out.to_str().expect("utf-8")];
        args.extend_from_slice(extra);
        run(&args).expect_err("refused")
    };
    assert!(demos(&["--objects", "eggplant,eggplant"]).contains("--objects names eggplant twice"));
    assert!(
        demos(&["--per-object", "18446744073709551615"]).contains("--per-object 18446744073709551615 must be at most")
    );
    assert!(demos(&["--retry-share", "1.5"]).contains("retry share 1.5 must be in [0, 1]"));
    assert!(!out.exists(), "nothing written");
}

#[test]
fn a_folder_another_writer_holds_is_refused_and_left_as_it_was() {
    let tmp = tempfile::tempdir().expect("dir");
    let out = tmp.path().join("d");
    generate(&out, "teleop", "2");
    let before = e2e::tree_bytes(&out);
    // Another writer holds the folder (here this process, as a second `harness demos` would).
    let held = scenarios::FolderLock::acquire(&out).expect("lock");
    let err = run(&["demos", "--style", "human", "--per-object", "1", "--out", out.to_str().expect("utf-8")])
        .expect_err("refused");
    assert!(err.contains(&format!("is in use by another process (pid {},", std::process::id())), "{err}");
    drop(held);
    assert_eq!(e2e::tree_bytes(&out), before, "nothing was written");
}
