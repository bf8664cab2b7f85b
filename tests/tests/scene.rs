//! `harness scene` as a user runs it.

use std::path::Path;

fn png_size(path: &Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).expect("open png")));
    let reader = decoder.read_info().expect("a valid PNG");
    (reader.info().width, reader.info().height)
}

#[test]
fn scene_writes_the_three_views_at_both_sizes_and_the_tactile_reading() {
    let out = tempfile::tempdir().expect("temp dir");
    let dir = out.path().join("hand");
    harness::run([
        "harness",
        "scene",
        "--task",
        "grasp",
        "--object",
        "banana",
        "--embodiment",
        "human",
        "--seed",
        "4",
        "--out",
        dir.to_str().expect("utf-8 path"),
    ])
    .expect("harness scene");
    for view in ["side_left", "side_right", "wrist"] {
        assert_eq!(png_size(&dir.join(format!("{view}.png"))), (64, 64), "{view}");
        assert_eq!(png_size(&dir.join(format!("{view}_large.png"))), (384, 384), "{view}");
    }
    assert_eq!(png_size(&dir.join("views.png")), (3 * 384, 384));
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("tactile.json")).expect("tactile.json")).expect("JSON");
    assert_eq!(state["object"], "banana");
    assert_eq!(state["embodiment"], "human");
    assert_eq!(state["seed"], 4);
    assert_eq!(state["tactile"]["left"].as_array().map(Vec::len), Some(16));
    assert_eq!(state["tactile_sums"], serde_json::json!([0.0, 0.0]), "nothing touches the pads at rest");
}

#[test]
fn scene_refuses_unknown_names_with_the_alternatives() {
    let out = tempfile::tempdir().expect("temp dir");
    let err = harness::run(["harness", "scene", "--object", "apple", "--out", out.path().to_str().expect("utf-8")])
        .expect_err("apple is no object");
    let message = err.to_string();
    assert!(message.contains("unknown object `apple`") && message.contains("eggplant"), "{message}");

    let err = harness::run(["harness", "scene", "--task", "peg", "--object", "hammer", "--out", "unused"])
        .expect_err("the hammer is not in the peg task");
    assert!(format!("{err:#}").contains("not part of task `peg`"), "{err:#}");
}
