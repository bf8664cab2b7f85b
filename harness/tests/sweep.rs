//! The smoke sweep end to end, as CI and users run it: every output, kill and resume, shards
//! aggregated, the regression check, and configs refused before any work.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn sweep(out: &Path, cache: &Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_harness"));
    cmd.args(["sweep", "--preset", "smoke", "--out"])
        .arg(out)
        .arg("--cache")
        .arg(cache)
        .args(extra)
        .env_remove("CANDLE_NUM_THREADS")
        .env_remove("RAYON_NUM_THREADS")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
    cmd
}

fn succeeds(mut cmd: Command) {
    let output = cmd.output().expect("run harness");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn harness(args: &[&str]) -> Result<(), String> {
    harness::run(std::iter::once("harness").chain(args.iter().copied())).map_err(|e| format!("{e:#}"))
}

#[test]
fn the_smoke_sweep_writes_its_report_resumes_after_a_kill_and_shards_aggregate_to_the_same_results() {
    let tmp = tempfile::tempdir().expect("dir");
    let (cache, straight) = (tmp.path().join("cache"), tmp.path().join("straight"));
    let mut first = sweep(&straight, &cache, &[]);
    let output = first.stdout(std::process::Stdio::piped()).output().expect("run harness");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    // Off a terminal the progress bars are hidden; every policy trained and every cell evaluated
    // still gets its line, counted against the stage's total.
    let stdout = String::from_utf8_lossy(&output.stdout);
    let trained = stdout.lines().filter(|l| l.starts_with("train ")).count();
    assert!(trained > 0 && stdout.contains(&format!("train {trained}/{trained}: policy ")), "{stdout}");
    let evaluated: Vec<&str> = stdout.lines().filter(|l| l.starts_with("eval ")).collect();
    assert_eq!(evaluated.len(), 16, "{stdout}");
    assert!(evaluated[15].starts_with("eval 16/16: ") && evaluated[15].contains("/2 (95% interval "), "{stdout}");
    for file in [
        "trials.csv",
        "summary.csv",
        "success_vs_demos.svg",
        "success_vs_demos.png",
        "generalization.md",
        "tactile.svg",
        "tactile.png",
        "latents.png",
        "probe/probe.json",
        "probe/probe.png",
        "report.md",
        "config.toml",
        "gifs/dp_jif-notouch-grasp-eggplant-1/trial_0.gif",
    ] {
        assert!(straight.join(file).is_file(), "{file} is written");
    }
    let trials = read(&straight.join("trials.csv"));
    // 16 cells of 2 trials: the curve (4 methods, the state oracle too, x 2 counts), the object
    // table (4 methods x lego), the ablation (grasp and peg, with and without touch), shared cells
    // counted once.
    assert_eq!(trials.lines().count(), 1 + 16 * 2, "{trials}");
    assert!(trials.lines().skip(1).all(|l| l.split(',').count() == 11), "{trials}");
    let summary = read(&straight.join("summary.csv"));
    assert!(summary.contains("dp_jif,1,peg,peg,2,"), "{summary}");
    let report = read(&straight.join("report.md"));
    assert!(report.contains("68.8%") && report.contains("## Wall time per stage"), "{report}");
    assert!(
        report.contains("Pre-trained encoders (JIF, TCL) are fine-tuned with their policies"),
        "the default: {report}"
    );
    // The probe table: the references, both encoders and the DP baseline's CNNs, a row each.
    for name in ["| pixels (PCA 64) |", "| random encoder |", "| JIF |", "| TCL |"] {
        assert!(report.contains(name), "the probe table has a row {name}: {report}");
    }
    assert!(report.contains("| DP's CNNs |") && report.contains("object_x R^2"), "{report}");
    assert!(report.contains("4 teleop demos of the eggplant from validation-domain scenes"), "{report}");
    // The claims come first, each with its verdict.
    let claims = report.find("## The paper's claims, checked").expect("the claims section");
    assert!(claims < report.find("## Success rate against robot demos").expect("the curve"), "{report}");
    for claim in ["| With 10 robot demos or fewer,", "| Across objects,", "| Touch helps", "| Every method"] {
        assert!(report.contains(claim), "the claim {claim} is checked: {report}");
    }
    // Then every pair of methods at every demo count, paired over the 2 states both ran.
    let paired = report.find("## Paired comparisons").expect("the paired comparisons");
    assert!(claims < paired && paired < report.find("## Success rate against robot demos").expect("curve"));
    for row in [
        "| 1 | DP + JIF against DP |",
        "| 3 | DP + TCL against DP |",
        "| 2 | DP + JIF with touch against without, peg |",
    ] {
        let line = report.lines().find(|l| l.starts_with(row)).unwrap_or_else(|| panic!("a row {row}: {report}"));
        assert_eq!(line.split(" | ").nth(3), Some("2"), "both cells' 2 trials pair: {line}");
    }
    // The sweep restarts itself with one candle thread (its workers must not share candle's pool)
    // and rayon's thread count spelled out (else candle counts the cores before every product).
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let settings = format!("the cores shared among them (CANDLE_NUM_THREADS=1, RAYON_NUM_THREADS={threads})");
    assert!(report.contains(&settings), "{report}");
    let svg = read(&straight.join("success_vs_demos.svg"));
    assert!(svg.contains("DP + JIF") && svg.contains("robot demos"), "the legend and axis are text in the SVG");
    assert!(svg.contains("DP (state, oracle)"), "the oracle's curve is drawn");
    let labels: Vec<&str> = svg.lines().map(str::trim).collect();
    assert!(labels.contains(&"1") && labels.contains(&"3"), "the x axis is labelled at the demo counts 1 and 3");
    let tactile = read(&straight.join("tactile.svg"));
    assert!(tactile.lines().any(|l| l.trim() == "2"), "the ablation's single demo count (2) has its tick");
    let table = read(&straight.join("generalization.md"));
    let oracle = table.lines().find(|l| l.starts_with("| DP (state, oracle) |")).expect("the oracle's row");
    assert!(!oracle.contains("**"), "the oracle is a reference, never the best of a column: {oracle}");
    assert!(table.lines().any(|l| l.starts_with("| DP |") && l.contains("**")), "{table}");

    // Killed during training, started again: the same trials and summary.
    let (cache2, killed) = (tmp.path().join("cache2"), tmp.path().join("killed"));
    let mut child = sweep(&killed, &cache2, &[]).stderr(std::process::Stdio::null()).spawn().expect("spawn");
    let deadline = Instant::now() + Duration::from_secs(300);
    let policies = cache2.join("policies");
    while std::fs::read_dir(&policies).map_or(0, |d| d.count()) < 2 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("kill");
    child.wait().expect("wait");
    assert!(!killed.join("report.md").exists(), "the kill came before the end");
    succeeds(sweep(&killed, &cache2, &[]));
    assert_eq!(read(&killed.join("trials.csv")), trials);
    assert_eq!(read(&killed.join("summary.csv")), summary);

    // Two shards on the warm cache, aggregated: the same files as one unsharded run.
    let shards: Vec<_> = (0..2).map(|i| tmp.path().join(format!("shard{i}"))).collect();
    for (i, dir) in shards.iter().enumerate() {
        succeeds(sweep(dir, &cache, &["--shard", &format!("{i}/2")]));
        assert!(!dir.join("report.md").exists(), "a shard writes no report");
    }
    let merged = tmp.path().join("merged");
    let dirs: Vec<&str> = shards.iter().map(|d| d.to_str().expect("utf-8")).collect();
    harness(&["aggregate", dirs[0], dirs[1], "--out", merged.to_str().expect("utf-8")]).expect("aggregate");
    for file in ["trials.csv", "summary.csv", "generalization.md"] {
        assert_eq!(read(&merged.join(file)), read(&straight.join(file)), "{file}");
    }

    // The regression check: identical results pass; a planted drop and a missing cell fail.
    let (base, new) = (straight.to_str().expect("utf-8"), merged.to_str().expect("utf-8"));
    harness(&["compare", base, new]).expect("identical results pass");
    let planted = tmp.path().join("planted");
    std::fs::create_dir_all(&planted).expect("dir");
    let strong = summary.replacen("dp_jif,0,grasp,eggplant,1,0,0,2,", "dp_jif,0,grasp,eggplant,1,0,15,15,", 1);
    let weak = summary.replacen("dp_jif,0,grasp,eggplant,1,0,0,2,", "dp_jif,0,grasp,eggplant,1,0,3,15,", 1);
    assert_ne!(strong, summary, "the planted row exists");
    std::fs::write(planted.join("base.csv"), &strong).expect("write");
    std::fs::write(planted.join("new.csv"), &weak).expect("write");
    let p = |name: &str| planted.join(name).to_str().expect("utf-8").to_owned();
    let err = harness(&["compare", &p("base.csv"), &p("new.csv")]).expect_err("a drop from 15/15 to 3/15 fails");
    assert!(err.contains("dp_jif,0,grasp,eggplant,1,0 dropped"), "{err}");
    let missing: String =
        summary.lines().filter(|l| !l.starts_with("dp,0,grasp,lego")).map(|l| format!("{l}\n")).collect();
    std::fs::write(planted.join("missing.csv"), missing).expect("write");
    let err = harness(&["compare", base, &p("missing.csv")]).expect_err("a missing cell fails");
    assert!(err.contains("dp,0,grasp,lego,3,0 is missing"), "{err}");

    // Each folder names the build that made it, and the report says which: resuming or
    // aggregating results of another build is refused before any work.
    let code = read(&straight.join("code.txt"));
    let (version, fingerprint) = code.trim().split_once(' ').expect("version and fingerprint");
    assert_eq!(version, env!("CARGO_PKG_VERSION"));
    assert!(report.contains(&format!("JIF bench {version} (code fingerprint {fingerprint};")), "{report}");
    assert_eq!(read(&merged.join("code.txt")), code, "the shards' build, carried to the merged report");
    std::fs::write(shards[1].join("code.txt"), "0.1.0 0123456789abcdef\n").expect("write");
    let err = harness(&["aggregate", dirs[0], dirs[1], "--out", merged.to_str().expect("utf-8")]).expect_err("mixed");
    assert!(err.contains("different builds") && err.contains("0.1.0 0123456789abcdef"), "{err}");
    let output = sweep(&shards[1], &cache, &["--shard", "1/2"]).output().expect("run harness");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success() && stderr.contains("holds results of other code"), "{stderr}");
    assert_eq!(read(&shards[1].join("code.txt")), "0.1.0 0123456789abcdef\n", "left as it was");
    // Folders that recorded no build, merged where a report of a recorded one was: the merged
    // report names none, rather than the build its folder held before.
    for dir in &shards {
        std::fs::remove_file(dir.join("code.txt")).expect("remove");
    }
    harness(&["aggregate", dirs[0], dirs[1], "--out", merged.to_str().expect("utf-8")]).expect("aggregate");
    assert!(!merged.join("code.txt").exists(), "no stale build record");
    let unrecorded = read(&merged.join("report.md"));
    assert!(unrecorded.contains("A build that did not record its code (no code.txt;"), "{unrecorded}");
}

#[test]
fn bad_configs_are_refused_before_any_work() {
    let tmp = tempfile::tempdir().expect("dir");
    let out = tmp.path().join("out");
    for (text, expected) in [
        ("trials = 0\n", "`trials` must be at least 1"),
        ("robot_demo = [1]\n", "unknown config key `robot_demo`"),
        ("objects = [\"teapot\"]\n", "teapot"),
        ("train_lr = 2.0\n", "`train_lr`"),
    ] {
        let file = tmp.path().join("sweep.toml");
        std::fs::write(&file, text).expect("write");
        let err = harness(&["sweep", "--config", file.to_str().expect("utf-8"), "--out", out.to_str().expect("utf-8")])
            .expect_err(text);
        assert!(err.contains(expected), "{text}: {err}");
        assert!(!out.exists(), "nothing was started for {text}");
    }
    let err = harness(&["sweep", "--preset", "smoke", "--shard", "2/2", "--out", "unused"]).expect_err("bad shard");
    assert!(err.contains("below the count"), "{err}");
}

#[test]
fn the_learning_check_fails_on_an_under_trained_policy() {
    // CI's learning check with the oracle's training cut from its epoch budget to 20 steps: a
    // policy that has not learned the grasp, which the comparison with the baseline must catch.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let config = read(&root.join(".ci/learning.toml"));
    assert!(config.contains("train_steps = 20000"), "{config}");
    let tmp = tempfile::tempdir().expect("dir");
    let planted = tmp.path().join("under_trained.toml");
    std::fs::write(&planted, config.replace("train_steps = 20000", "train_steps = 20")).expect("write");
    let (out, cache) = (tmp.path().join("out"), tmp.path().join("cache"));
    let mut sweep = Command::new(env!("CARGO_BIN_EXE_harness"));
    sweep.arg("sweep").arg("--config").arg(&planted).arg("--out").arg(&out).arg("--cache").arg(&cache);
    sweep.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped());
    succeeds(sweep);
    let baseline = root.join("reports/baseline/learning");
    let err = harness(&["compare", baseline.to_str().expect("utf-8"), out.to_str().expect("utf-8")])
        .expect_err("a regression");
    assert!(err.contains("1 regression(s)") && err.contains("dp_state"), "{err}");
}

#[test]
fn encoders_are_fine_tuned_with_their_policies_or_frozen_and_the_probe_reads_both() {
    let tmp = tempfile::tempdir().expect("dir");
    let run = |training: &str| {
        let dir = tmp.path().join(training);
        let config = tmp.path().join(format!("{training}.toml"));
        let text = format!(
            "preset = \"smoke\"\nmethods = [\"dp_jif\"]\nrobot_demos = [1]\nobjects = [\"eggplant\"]\n\
             generalization_demos = 1\ntactile_ablation = false\nend_to_end_steps = 5\nencoder_training = \"{training}\"\n"
        );
        std::fs::write(&config, text).expect("write");
        let (out, cache) = (dir.join("out"), dir.join("cache"));
        let mut cmd = sweep(&out, &cache, &[]);
        cmd.args(["--config", config.to_str().expect("utf-8")]);
        succeeds(cmd);
        let keys: Vec<serde_json::Value> = std::fs::read_dir(cache.join("policies"))
            .expect("policies")
            .map(|e| serde_json::from_str(&read(&e.expect("entry").path().join("key.json"))).expect("key"))
            .collect();
        assert_eq!(keys.len(), 1, "one policy");
        let probe: serde_json::Value = serde_json::from_str(&read(&out.join("probe/probe.json"))).expect("probe.json");
        (read(&out.join("report.md")), keys[0]["artifact"]["policy"].clone(), probe)
    };
    let spread = |probe: &serde_json::Value, name: &str| {
        let rows = probe["results"].as_array().expect("rows");
        rows.iter().find(|r| r["name"] == name).map(|row| row["spread"]["mean_std"].as_f64().expect("mean_std"))
    };

    let (report, policy, probe) = run("fine_tuned");
    assert!(report.contains("Pre-trained encoders (JIF, TCL) are fine-tuned with their policies"), "{report}");
    assert_eq!(policy["fine_tune"], true, "{policy}");
    assert_eq!(policy["budget"]["epochs"]["max_steps"], 5, "the end-to-end budget: {policy}");
    // The policy's encoder is no longer the pre-trained one: its latents spread differently.
    let (pretrained, tuned) = (spread(&probe, "JIF"), spread(&probe, "JIF, fine-tuned"));
    assert!(pretrained.is_some() && tuned.is_some() && pretrained != tuned, "{probe}");

    let (report, policy, probe) = run("frozen");
    assert!(report.contains("Pre-trained encoders (JIF, TCL) are frozen"), "{report}");
    assert_eq!(policy["fine_tune"], false, "{policy}");
    assert_eq!(policy["budget"]["epochs"]["max_steps"], 6, "the cached-latent budget: {policy}");
    assert_eq!(spread(&probe, "JIF"), pretrained, "the same pre-trained encoder");
    assert_eq!(spread(&probe, "JIF, fine-tuned"), None, "{probe}");
}

/// A smoke sweep of the eggplant curve alone at one demo count, with `fields` added to its config,
/// run in `dir`; its result folder and cache.
fn eggplant_sweep(dir: &Path, fields: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let config = dir.join("sweep.toml");
    let base = "preset = \"smoke\"\nrobot_demos = [1]\nobjects = [\"eggplant\"]\ngeneralization_demos = 0\n\
                tactile_ablation = false\nprobe_demos = 0\n";
    std::fs::write(&config, format!("{base}{fields}")).expect("write");
    let (out, cache) = (dir.join("out"), dir.join("cache"));
    let mut cmd = sweep(&out, &cache, &[]);
    cmd.args(["--config", config.to_str().expect("utf-8")]);
    succeeds(cmd);
    (out, cache)
}

#[test]
fn training_seeds_retrain_each_cell_on_the_same_demos_and_the_report_pools_them() {
    let tmp = tempfile::tempdir().expect("dir");
    let (out, cache) = eggplant_sweep(tmp.path(), "methods = [\"dp\", \"dp_jif\"]\ntraining_seeds = 2\n");
    let mut cells: Vec<String> = std::fs::read_dir(out.join("cells"))
        .expect("cells")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    cells.sort();
    assert_eq!(
        cells,
        [
            "dp-notouch-grasp-eggplant-1-seed1.json",
            "dp-notouch-grasp-eggplant-1.json",
            "dp_jif-notouch-grasp-eggplant-1-seed1.json",
            "dp_jif-notouch-grasp-eggplant-1.json"
        ]
    );
    // Each seed trains its own encoder and policies, from the same demos.
    let keys = |kind: &str| -> Vec<serde_json::Value> {
        let mut keys: Vec<serde_json::Value> = std::fs::read_dir(cache.join(kind))
            .expect(kind)
            .map(|e| serde_json::from_str(&read(&e.expect("entry").path().join("key.json"))).expect("key"))
            .collect();
        keys.sort_by_key(|k| k.to_string());
        keys
    };
    let encoders = keys("encoders");
    let seeds: Vec<&serde_json::Value> = encoders.iter().map(|k| &k["artifact"]["encoder"]["seed"]).collect();
    assert_eq!(encoders.len(), 2, "one JIF encoder per seed: {encoders:?}");
    assert!(seeds.contains(&&serde_json::json!(0)) && seeds.contains(&&serde_json::json!(1)), "{seeds:?}");
    assert_eq!(encoders[0]["artifact"]["encoder"]["data"], encoders[1]["artifact"]["encoder"]["data"]);
    let policies = keys("policies");
    assert_eq!(policies.len(), 4, "two methods x two seeds");
    let data: Vec<&serde_json::Value> = policies.iter().map(|k| &k["artifact"]["policy"]["data"]).collect();
    assert!(data.iter().all(|d| *d == data[0]), "the same robot demos: {data:?}");
    // Both seeds in the summary; the report pools them and shows each; no object table.
    let summary = read(&out.join("summary.csv"));
    assert!(summary.starts_with("method,tactile,task,object,demos,training_seed,successes,trials,"), "{summary}");
    assert!(summary.contains("\ndp,0,grasp,eggplant,1,0,") && summary.contains("\ndp,0,grasp,eggplant,1,1,"));
    let report = read(&out.join("report.md"));
    assert!(report.contains("2 cells, 2 trials each for each of 2 training seeds"), "{report}");
    assert!(report.contains("## Training seeds") && report.contains("| cell | seed 0 | seed 1 | pooled |"), "{report}");
    let row = report.lines().find(|l| l.starts_with("| DP, grasp eggplant, 1 demos |")).expect("DP's seed row");
    assert!(row.contains("/4 ("), "pooled over 2 x 2 trials: {row}");
    assert!(!out.join("generalization.md").exists() && !report.contains("Object generalization"), "{report}");
    // A seed not yet evaluated is missing in its own column; the others stay in theirs.
    std::fs::remove_file(out.join("cells/dp-notouch-grasp-eggplant-1.json")).expect("remove");
    let partial = tmp.path().join("partial");
    harness(&["aggregate", out.to_str().expect("utf-8"), "--out", partial.to_str().expect("utf-8")])
        .expect("aggregate");
    let report = read(&partial.join("report.md"));
    let row = report.lines().find(|l| l.starts_with("| DP, grasp eggplant, 1 demos |")).expect("DP's seed row");
    assert!(row.starts_with("| DP, grasp eggplant, 1 demos | missing | 0/2 | 0/2 ("), "{row}");
}

#[test]
fn a_sweep_at_validation_states_says_so_and_starts_its_trials_there() {
    use scenarios::{Object, SeedDomain, episode_seed};
    let tmp = tempfile::tempdir().expect("dir");
    let (out, _) = eggplant_sweep(tmp.path(), "methods = [\"dp_state\"]\nvalidation_states = true\n");
    let trials = read(&out.join("trials.csv"));
    let seeds: Vec<String> = trials.lines().skip(1).map(|l| l.split(',').nth(7).expect("seed").to_owned()).collect();
    let expected: Vec<String> =
        (0..2).map(|i| episode_seed(SeedDomain::Validation, 0, Object::Eggplant, i).to_string()).collect();
    assert_eq!(seeds, expected, "{trials}");
    let report = read(&out.join("report.md"));
    assert!(report.contains("**Validation states**") && report.contains("`episode_seed(validation, 0,"), "{report}");
}
