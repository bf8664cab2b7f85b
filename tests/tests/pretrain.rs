//! `harness pretrain` on a small human dataset, as a user runs it.

fn run(args: &[&str]) -> Result<(), String> {
    harness::run(std::iter::once("harness").chain(args.iter().copied())).map_err(|e| format!("{e:#}"))
}

#[test]
fn pretraining_on_demos_writes_a_loadable_encoder_for_both_methods() {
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
        run(&[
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
        ])
        .expect("pretrain");
        let log = std::fs::read_to_string(out.join("losses.csv")).expect("losses.csv");
        assert_eq!(log.lines().count(), 4, "{method}: header and three steps");
        let (config, _, params) =
            policies::pretrain::load_encoder(&out.join("encoder.safetensors"), &candle_core::Device::Cpu)
                .expect("encoder");
        assert!(config.tactile && params.count().expect("count") > 10_000, "{method}");
    }
    let err =
        run(&["pretrain", "--data", tmp.path().to_str().expect("utf-8"), "--out", "unused"]).expect_err("no dataset");
    assert!(err.contains("not a dataset"), "{err}");
}
