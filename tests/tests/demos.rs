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
fn validation_demos_draw_their_scenes_from_the_validation_domain_and_never_extend_demo_ones() {
    let tmp = tempfile::tempdir().expect("dir");
    let make = |dir: &Path, extra: &[&str]| {
        let out = dir.to_str().expect("utf-8");
        let args = ["demos", "--style", "teleop", "--objects", "eggplant", "--per-object", "2", "--image-size", "16"];
        run(&[&args[..], extra, &["--out", out]].concat())
    };
    let (held_out, demo) = (tmp.path().join("held_out"), tmp.path().join("demo"));
    make(&held_out, &["--validation"]).expect("validation demos");
    make(&demo, &[]).expect("demos");
    let seeds = |dir: &Path| -> Vec<u64> {
        datasets::Dataset::open(dir).expect("open").episodes().iter().map(|e| e.seed).collect()
    };
    let domains: Vec<_> = seeds(&held_out).into_iter().map(scenarios::seed_domain).collect();
    assert_eq!(domains, [Some(scenarios::SeedDomain::Validation); 2]);
    assert!(seeds(&demo).iter().all(|&s| scenarios::seed_domain(s) == Some(scenarios::SeedDomain::Demo)));
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(held_out.join("meta/info.json")).expect("info")).expect("json");
    assert_eq!(info["jif_bench"]["spec"]["seed_domain"], "validation", "{info}");
    let err = make(&demo, &["--validation"]).expect_err("validation scenes added to a demo dataset");
    assert!(err.contains("seed_domain"), "{err}");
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
    assert!(
        demos(&["--threads", "18446744073709551615"]).contains("--threads 18446744073709551615 must be in 1..=4096")
    );
    assert!(
        demos(&["--episodes-per-file", "18446744073709551615"])
            .contains("--episodes-per-file 18446744073709551615 must be at most")
    );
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

#[test]
fn check_decodes_every_image_and_recomputes_the_statistics() {
    let tmp = tempfile::tempdir().expect("dir");
    let good = tmp.path().join("good");
    generate(&good, "teleop", "2");
    let check = |dir: &Path, fast: bool| {
        let mut args = vec!["demos", "--check", dir.to_str().expect("utf-8")];
        if fast {
            args.push("--fast");
        }
        run(&args)
    };
    check(&good, false).expect("an intact dataset passes");
    let copy = |name: &str| {
        let dir = tmp.path().join(name);
        for (file, bytes) in e2e::tree_bytes(&good) {
            let path = dir.join(file);
            std::fs::create_dir_all(path.parent().expect("parent")).expect("dir");
            std::fs::write(path, bytes).expect("write");
        }
        dir
    };

    // One flipped byte inside a PNG frame of a data file: the structure is intact.
    let flipped = copy("flipped");
    let data = flipped.join("data/chunk-000/file-001.parquet");
    let mut bytes = std::fs::read(&data).expect("data file");
    let png = bytes.windows(8).position(|w| w == b"\x89PNG\r\n\x1a\n").expect("a PNG frame");
    let idat = png + bytes[png..].windows(4).position(|w| w == b"IDAT").expect("image data") + 8;
    bytes[idat] ^= 0x5a;
    std::fs::write(&data, &bytes).expect("write");
    check(&flipped, true).expect("the structural check does not decode images");
    let err = check(&flipped, false).expect_err("a corrupt frame");
    assert!(err.contains("file-001.parquet") && err.contains("episode 2 (rows") && err.contains("PNG"), "{err}");

    // Statistics that are finite but wrong.
    let wrong = copy("wrong_stats");
    let stats_path = wrong.join("meta/stats.json");
    let mut stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&stats_path).expect("stats")).expect("json");
    stats["observation.state"]["mean"][2] = serde_json::json!(0.5);
    std::fs::write(&stats_path, serde_json::to_vec(&stats).expect("json")).expect("write");
    check(&wrong, true).expect("finite statistics pass the structural check");
    let err = check(&wrong, false).expect_err("wrong statistics");
    assert!(err.contains("stats.json: `observation.state` mean[2] is 0.5, the frames give"), "{err}");

    // A missing task table fails either check.
    let no_tasks = copy("no_tasks");
    std::fs::remove_file(no_tasks.join("meta/tasks.parquet")).expect("remove");
    for fast in [true, false] {
        let err = check(&no_tasks, fast).expect_err("no tasks");
        assert!(err.contains("meta/tasks.parquet"), "{err}");
    }
}
