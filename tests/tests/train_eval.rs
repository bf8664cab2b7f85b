//! `harness train` in its three encoder modes and `harness eval` in closed loop, as a user runs
//! them on small datasets.

fn run(args: &[&str]) -> Result<(), String> {
    harness::run(std::iter::once("harness").chain(args.iter().copied())).map_err(|e| format!("{e:#}"))
}

fn demos(style: &str, out: &std::path::Path, episodes: &str) {
    run(&[
        "demos",
        "--style",
        style,
        "--objects",
        "eggplant",
        "--per-object",
        episodes,
        "--image-size",
        "16",
        "--out",
        out.to_str().expect("utf-8"),
    ])
    .expect("demos");
}

#[test]
fn policies_train_on_teleop_demos_in_every_encoder_mode_and_run_in_closed_loop() {
    let tmp = tempfile::tempdir().expect("dir");
    let p = |name: &str| tmp.path().join(name).to_str().expect("utf-8").to_owned();
    demos("human", &tmp.path().join("human"), "3");
    // Three episodes to train on and one held out for validation.
    demos("teleop", &tmp.path().join("teleop"), "4");
    run(&["pretrain", "--data", &p("human"), "--steps", "2", "--batch", "4", "--out", &p("jif")]).expect("pretrain");

    let teleop = p("teleop");
    let train = |extra: &[&str], out: &str| {
        let demos = if extra.contains(&"--demos") { vec![] } else { vec!["--demos", "2"] };
        let mut args = vec!["train", "--data", &teleop, "--steps", "3", "--batch", "4", "--val-episodes", "1"];
        args.extend_from_slice(&demos);
        args.extend_from_slice(extra);
        let out = p(out);
        args.extend_from_slice(&["--out", &out]);
        run(&args)
    };
    train(&["--encoder", &p("jif")], "frozen").expect("frozen encoder");
    assert!(tmp.path().join("frozen/latents.safetensors").is_file(), "the frozen encoder's latents are cached");
    train(&["--encoder", &p("jif"), "--fine-tune"], "fine").expect("fine-tuned encoder");
    assert!(!tmp.path().join("fine/latents.safetensors").exists());

    // The DP baseline from initial weights the user brings: a stem for the CNN of every view.
    let init = tmp.path().join("init.safetensors");
    let stem = candle_core::Tensor::full(0.1f32, (16, 3, 3, 3), &candle_core::Device::Cpu).expect("stem");
    candle_core::safetensors::save(&std::collections::HashMap::from([("stem.weight".to_owned(), stem)]), &init)
        .expect("write init");
    train(&["--encoder", "none", "--init-weights", &p("init.safetensors")], "dp").expect("baseline");
    let err = train(&["--encoder", "none", "--init-weights", &p("teleop")], "bad").expect_err("not a file");
    assert!(err.contains("initial weights"), "{err}");
    let err = train(&["--encoder", "none"], "dp").expect_err("other initial weights in the same folder");
    assert!(err.contains("another config"), "{err}");
    // Numbers out of range, refused before any data is read.
    for (flag, value, message) in [
        ("--steps", "18446744073709551615", "--steps 18446744073709551615 must be in 1..=100000000"),
        ("--batch", "100000", "--batch 100000 must be in 1..=65536"),
        ("--lr", "2", "--lr 2 must be in (0, 1)"),
    ] {
        let out = p("bounds");
        let args = ["train", "--data", &teleop, "--demos", "2", "--encoder", "state", flag, value, "--out", &out];
        let err = run(&args).expect_err(flag);
        assert!(err.contains(message), "{err}");
    }
    assert!(!tmp.path().join("bounds").exists(), "nothing written");
    let err = train(&["--encoder", &p("jif"), "--demos", "9"], "many").expect_err("more demos than episodes");
    assert!(err.contains("--demos 9 must be in 1..=3"), "{err}");
    let err = train(&["--encoder", &p("jif"), "--demos", "4"], "many").expect_err("the held-out episode too");
    assert!(err.contains("less the 1 held out for validation"), "{err}");
    let err = run(&[
        "train",
        "--encoder",
        "state",
        "--data",
        &teleop,
        "--demos",
        "1",
        "--val-episodes",
        "4",
        "--out",
        &p("many"),
    ])
    .expect_err("no episode left");
    assert!(err.contains("leaves none of the dataset's 4 for training"), "{err}");
    // The privileged-state oracle: no images, the object's pose in the state; absolute targets by
    // default, so its config records them.
    train(&["--encoder", "state"], "state").expect("state oracle");
    let config = std::fs::read_to_string(tmp.path().join("state/config.json")).expect("config");
    assert!(config.contains("\"state_only\"") && config.contains("\"absolute\""), "{config}");
    // The last step is validated on the held-out episode: its scores fill the validation columns.
    let losses = std::fs::read_to_string(tmp.path().join("state/losses.csv")).expect("losses");
    let last: Vec<&str> = losses.lines().last().expect("a row").split(',').collect();
    assert_eq!(last.len(), 9, "{losses}");
    assert!(last[4..].iter().all(|v| v.parse::<f64>().is_ok_and(f64::is_finite)), "{losses}");
    assert_eq!(&std::fs::read(tmp.path().join("state/losses.png")).expect("plot")[1..4], b"PNG");
    let err = train(&["--encoder", "state", "--init-weights", &p("init.safetensors")], "bad").expect_err("no CNN");
    assert!(err.contains("has none"), "{err}");
    train(&["--encoder", "none", "--actions", "delta", "--no-tactile"], "delta").expect("delta actions");
    let err = train(&["--encoder", "none", "--actions", "velocity"], "bad").expect_err("no such targets");
    assert!(err.contains("unknown action targets `velocity`"), "{err}");
    let err = run(&["train", "--encoder", "none", "--data", &p("human"), "--demos", "1", "--out", &p("h")])
        .expect_err("human demos have no actions");
    assert!(err.contains("without actions"), "{err}");

    for policy in ["frozen", "fine", "dp", "state", "delta"] {
        let out = p(&format!("eval_{policy}"));
        run(&["eval", "--policy", &p(policy), "--trials", "2", "--gifs", "1", "--threads", "2", "--out", &out])
            .expect("eval");
        let trials = std::fs::read_to_string(tmp.path().join(format!("eval_{policy}/trials.csv"))).expect("trials");
        let rows: Vec<&str> = trials.lines().collect();
        assert_eq!(rows[0], "trial,seed,success,steps,failure");
        assert_eq!(rows.len(), 3, "{trials}");
        for row in &rows[1..] {
            let seed: u64 = row.split(',').nth(1).and_then(|s| s.parse().ok()).expect("seed");
            assert_eq!(scenarios::seed_domain(seed), Some(scenarios::SeedDomain::Eval), "{row}");
        }
        let gif = std::fs::read(tmp.path().join(format!("eval_{policy}/trial_0.gif"))).expect("gif");
        assert_eq!(&gif[..6], b"GIF89a");
    }
    let validation = p("eval_validation");
    run(&["eval", "--policy", &p("state"), "--trials", "1", "--gifs", "0", "--validation", "--out", &validation])
        .expect("validation rollouts");
    let trials = std::fs::read_to_string(tmp.path().join("eval_validation/trials.csv")).expect("trials");
    let seed: u64 = trials.lines().nth(1).and_then(|r| r.split(',').nth(1)?.parse().ok()).expect("seed");
    assert_eq!(scenarios::seed_domain(seed), Some(scenarios::SeedDomain::Validation), "{trials}");
    let one_thread = p("eval_dp_1");
    run(&["eval", "--policy", &p("dp"), "--trials", "2", "--gifs", "0", "--threads", "1", "--out", &one_thread])
        .expect("eval");
    assert_eq!(
        std::fs::read_to_string(tmp.path().join("eval_dp_1/trials.csv")).expect("one thread"),
        std::fs::read_to_string(tmp.path().join("eval_dp/trials.csv")).expect("two threads"),
        "the rows do not depend on the thread count"
    );
    // Bad evaluation requests, refused before any rollout.
    let bad = p("eval_bad");
    for (flag, value, message) in [
        ("--trials", "18446744073709551615", "--trials 18446744073709551615 must be in 1..=1000000"),
        ("--threads", "0", "--threads 0 must be in 1..=4096"),
        ("--actions-executed", "99", "actions executed per chunk 99 must be in 1..=16"),
    ] {
        let err = run(&["eval", "--policy", &p("state"), flag, value, "--out", &bad]).expect_err(flag);
        assert!(err.contains(message), "{err}");
    }
    let err = run(&["eval", "--policy", &p("missing"), "--out", &bad]).expect_err("no policy");
    assert!(err.contains("missing"), "{err}");
}
