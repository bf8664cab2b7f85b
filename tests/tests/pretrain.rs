//! `harness pretrain` on a small human dataset, as a user runs it.

fn run(args: &[&str]) -> Result<(), String> {
    harness::run(std::iter::once("harness").chain(args.iter().copied())).map_err(|e| format!("{e:#}"))
}

#[test]
fn pretraining_on_demos_writes_a_loadable_encoder_for_both_methods_and_probes_them() {
    let tmp = tempfile::tempdir().expect("dir");
    let data = tmp.path().join("human");
    let data_arg = data.to_str().expect("utf-8");
    run(&[
        "demos",
        "--style",
        "human",
        "--objects",
        "eggplant,lego",
        "--per-object",
        "2",
        "--image-size",
        "32",
        "--out",
        data_arg,
    ])
    .expect("demos");
    for method in ["jif", "tcl"] {
        let out = tmp.path().join(method);
        let out_arg = out.to_str().expect("utf-8");
        let mut args = vec![
            "pretrain",
            "--method",
            method,
            "--data",
            data_arg,
            "--steps",
            "3",
            "--batch",
            "4",
            "--checkpoint-every",
            "2",
            "--out",
            out_arg,
        ];
        if method == "jif" {
            args.extend(["--latent-action-dim", "2", "--frame-offset", "3", "--queries", "3"]);
        } else {
            args.push("--token-skip");
        }
        run(&args).expect("pretrain");
        let config: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("config.json")).expect("config.json")).expect("json");
        if method == "jif" {
            let jif = &config["jif"];
            assert_eq!(
                (jif["latent_action_dim"].as_u64(), jif["frame_offset"].as_u64(), jif["encoder"]["queries"].as_u64()),
                (Some(2), Some(3), Some(3)),
                "{config}"
            );
        }
        assert_eq!(config["jif"]["encoder"]["token_skip"].as_bool(), Some(method == "tcl"), "{config}");
        let log = std::fs::read_to_string(out.join("losses.csv")).expect("losses.csv");
        assert_eq!(log.lines().count(), 4, "{method}: header and three steps");
        let (config, _, params) =
            policies::training::pretrain::load_encoder(&out.join("encoder.safetensors"), &candle_core::Device::Cpu)
                .expect("encoder");
        assert!(config.tactile && params.count().expect("count") > 10_000, "{method}");
        // Pre-training probes its encoder on its own data, beside the references.
        let probe: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("probe.json")).expect("probe.json")).expect("json");
        let names: Vec<&str> =
            probe["results"].as_array().expect("results").iter().filter_map(|r| r["name"].as_str()).collect();
        assert_eq!(names, ["pixels (PCA 64)", "random encoder", &method.to_uppercase()], "{method}");
    }

    // The probe of both encoders beside the references, on the same frames.
    let probe = tmp.path().join("probe");
    let encoder = |method: &str| format!("{method}={}", tmp.path().join(method).display());
    let (jif, tcl) = (encoder("jif"), encoder("tcl"));
    let jif_tokens = format!("jif tokens={}", tmp.path().join("jif").display());
    let probe_arg = probe.to_str().expect("utf-8");
    let probe_args = |extra: &[&str]| -> Vec<String> {
        ["probe", "--data", data_arg, "--encoder", &jif, "--encoder", &tcl, "--out", probe_arg]
            .iter()
            .chain(extra)
            .map(|s| (*s).to_owned())
            .collect()
    };
    let run_owned = |args: Vec<String>| run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    run_owned(probe_args(&["--test-episodes", "1", "--view-tokens", &jif_tokens])).expect("probe");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(probe.join("probe.json")).expect("probe.json")).expect("json");
    let results = report["results"].as_array().expect("results");
    let names: Vec<&str> = results.iter().filter_map(|r| r["name"].as_str()).collect();
    assert_eq!(names, ["pixels (PCA 64)", "random encoder", "jif", "tcl", "jif tokens"]);
    for result in results {
        assert_eq!(result["r2"].as_array().map(Vec::len), Some(8), "{result}");
        let rank = result["spread"]["effective_rank"].as_f64().expect("rank");
        let dims = result["spread"]["dims"].as_f64().expect("dims");
        assert!(rank >= 1.0 && rank <= dims, "{result}");
    }
    // The latent is 64 wide; the view tokens are the three views' 64-wide CNN tokens side by side.
    let dims: Vec<u64> = results.iter().filter_map(|r| r["spread"]["dims"].as_u64()).collect();
    assert_eq!(dims, [64, 64, 64, 64, 192]);
    assert!(probe.join("probe.png").is_file() && probe.join("probe.md").is_file());
    let err = run_owned(probe_args(&["--test-episodes", "3"])).expect_err("too few episodes to train on");
    assert!(err.contains("4 episodes, 3 held out"), "{err}");
    let err = run(&["probe", "--data", data_arg, "--encoder", "jif", "--out", probe_arg]).expect_err("no name");
    assert!(err.contains("--encoder `jif` is not NAME=DIR"), "{err}");
    let err = run(&["probe", "--data", data_arg, "--encoder", &jif, "--encoder", &jif, "--out", probe_arg])
        .expect_err("a name twice");
    assert!(err.contains("`jif` is named twice"), "{err}");

    // Numbers out of range are refused before any work, with the field and its range.
    let unused = tmp.path().join("unused");
    let bounds = |flag: &str, value: &str| {
        run(&["pretrain", "--data", data_arg, flag, value, "--out", unused.to_str().expect("utf-8")])
            .expect_err("out of range")
    };
    assert!(bounds("--steps", "18446744073709551615").contains("steps 18446744073709551615 must be in 1..=100000000"));
    assert!(bounds("--batch", "1").contains("batch_size 1 must be in 2..=65536"));
    assert!(bounds("--lr", "3").contains("--lr 3 must be in (0, 1)"));
    assert!(
        bounds("--latent-action-dim", "0").contains("latent_action_dim, hidden_dim and frame_offset must be positive")
    );
    assert!(bounds("--queries", "0").contains("views, queries, layers and latent_dim must be positive"));
    let err = bounds("--frame-offset", "100000");
    assert!(err.contains("--frame-offset 100000 needs an episode longer than that; the longest in"), "{err}");
    assert!(!unused.join("losses.csv").exists(), "nothing trained");

    let err =
        run(&["pretrain", "--data", tmp.path().to_str().expect("utf-8"), "--out", "unused"]).expect_err("no dataset");
    assert!(err.contains("not a dataset"), "{err}");
}
