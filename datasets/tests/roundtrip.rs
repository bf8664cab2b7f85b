//! Datasets round-trip, resume to the same bytes, and refuse corrupt input by file name.

use datasets::{Dataset, DatasetError, DatasetSpec, DatasetWriter, Frame, Image, Recording};
use scenarios::{DemoStyle, Object, Phase, SeedDomain, Task};
use std::collections::BTreeMap;
use std::path::Path;

fn spec(style: DemoStyle) -> DatasetSpec {
    DatasetSpec {
        style,
        task: Task::Grasp,
        objects: vec![Object::Eggplant, Object::Hammer],
        episodes_per_object: 3,
        seed: 1,
        seed_domain: SeedDomain::Demo,
        fps: 10,
        image_width: 8,
        image_height: 6,
        cameras: vec!["side_left".into(), "side_right".into(), "wrist".into()],
        tactile_rows: 4,
        tactile_cols: 4,
        episodes_per_file: 2,
        retry_share: 0.5,
    }
}

/// A synthetic episode whose every value depends on (episode, frame, camera).
fn recording(spec: &DatasetSpec, episode: usize) -> Recording {
    let object = spec.objects[episode / spec.episodes_per_object];
    let frames = (0..5 + episode)
        .map(|f| Frame {
            images: (0..3)
                .map(|c| Image {
                    width: 8,
                    height: 6,
                    pixels: (0..8 * 6 * 3).map(|p| ((p + 7 * f + 31 * c + 13 * episode) % 256) as u8).collect(),
                })
                .collect(),
            tactile: (0..32).map(|t| (t + f) as f32 * 0.1).collect(),
            tactile_sums: [f as f32, episode as f32],
            state: [f as f32 * 0.01, 0.0, 0.2, 0.1, 0.08],
            environment_state: [0.05, -0.02 * f as f32, 0.03, episode as f32 * 0.5, 0.0, 0.0],
            action: spec.has_actions().then_some([0.01, -0.01, 0.0, 0.02, (f % 2) as f32]),
            phase: if f < 2 {
                Phase::PreGrasp
            } else if f < 4 {
                Phase::Grasp
            } else {
                Phase::PostGrasp
            },
        })
        .collect();
    Recording { object, seed: 100 + episode as u64, frames, retries: (episode % 2) as u32 }
}

fn write_all(dir: &Path, spec: &DatasetSpec, stop_after: Option<usize>) {
    let mut writer = DatasetWriter::open(dir, spec.clone()).expect("open");
    let total = spec.objects.len() * spec.episodes_per_object;
    for episode in writer.episodes_done()..total {
        if Some(episode) == stop_after {
            return; // an interrupted generation: dropped without finishing
        }
        writer.push(recording(spec, episode), episode as u64).expect("push");
    }
    let attempts: BTreeMap<Object, u64> = spec.objects.iter().map(|o| (*o, 3)).collect();
    writer.finish(&attempts).expect("finish");
}

#[test]
fn a_teleop_dataset_round_trips_through_the_reader() {
    let dir = tempfile::tempdir().expect("dir");
    let spec = spec(DemoStyle::Teleop);
    write_all(dir.path(), &spec, None);
    let dataset = Dataset::open(dir.path()).expect("open");
    assert_eq!(dataset.spec(), &spec);
    assert_eq!(dataset.episodes().len(), 6);
    assert_eq!(dataset.total_frames(), (5..11).sum::<usize>());
    for episode in 0..6 {
        let expected = recording(&spec, episode);
        let frames = dataset.read_episode(episode).expect("read");
        assert_eq!(dataset.episodes()[episode].object, expected.object);
        assert_eq!(dataset.episodes()[episode].seed, expected.seed);
        assert_eq!(dataset.episodes()[episode].retries, expected.retries);
        assert_eq!(frames, expected.frames, "episode {episode} reads back as written");
    }
    let state = &dataset.stats()["observation.state"];
    assert!((state.max[0] - 0.09).abs() < 1e-6 && state.min[0] == 0.0, "{state:?}");
    assert_eq!(dataset.stats()["observation.images.wrist"].count[0], 48 * 45);
    assert!(dir.path().join("meta/tasks.parquet").exists() && !dir.path().join("progress.json").exists());
    // Episodes 1 of the eggplant's 0..3 and 3 and 5 of the hammer's 3..6 retried a grasp.
    assert_eq!(dataset.yields()["eggplant"]["retried"], 1);
    assert_eq!(dataset.yields()["hammer"]["retried"], 2);
}

#[test]
fn a_human_dataset_has_no_action_column() {
    let dir = tempfile::tempdir().expect("dir");
    write_all(dir.path(), &spec(DemoStyle::Human), None);
    let dataset = Dataset::open(dir.path()).expect("open");
    let info: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("meta/info.json")).expect("info")).expect("json");
    assert!(info["features"].get("action").is_none());
    assert!(dataset.read_episode(0).expect("read").iter().all(|f| f.action.is_none()));
    assert!(!dataset.stats().contains_key("action"));
}

#[test]
fn an_interrupted_generation_is_incomplete_and_resumes_to_the_same_bytes() {
    let spec = spec(DemoStyle::Teleop);
    let straight = tempfile::tempdir().expect("dir");
    write_all(straight.path(), &spec, None);

    let resumed = tempfile::tempdir().expect("dir");
    write_all(resumed.path(), &spec, Some(5)); // two data files written, one episode lost in the buffer
    assert!(matches!(Dataset::open(resumed.path()), Err(DatasetError::Incomplete { .. })));
    let writer = DatasetWriter::open(resumed.path(), spec.clone()).expect("resume");
    assert_eq!(writer.episodes_done(), 4, "resumes after the last whole data file");
    assert_eq!(writer.last_attempt(Object::Hammer), Some(3));
    drop(writer);
    write_all(resumed.path(), &spec, None);
    e2e::assert_same_tree(straight.path(), resumed.path());

    let other = DatasetSpec { episodes_per_object: spec.episodes_per_object + 1, ..spec.clone() };
    let Err(err) = DatasetWriter::open(resumed.path(), other) else { panic!("another spec was accepted") };
    assert!(matches!(err, DatasetError::SpecMismatch { .. }));
    // The differing field, one line, not the whole spec.
    let field = format!("`episodes_per_object`: {} -> {}", spec.episodes_per_object, spec.episodes_per_object + 1);
    assert!(err.to_string().ends_with(&field), "{err}");
    // Validation scenes never extend a demo dataset.
    let held_out = DatasetSpec { seed_domain: SeedDomain::Validation, ..spec.clone() };
    let Err(err) = DatasetWriter::open(resumed.path(), held_out) else { panic!("another domain was accepted") };
    assert!(err.to_string().ends_with("`seed_domain`: \"demo\" -> \"validation\""), "{err}");
}

#[test]
fn corrupt_and_truncated_files_are_named_in_the_error() {
    let dir = tempfile::tempdir().expect("dir");
    write_all(dir.path(), &spec(DemoStyle::Teleop), None);
    let corrupt = |rel: &str, edit: &dyn Fn(Vec<u8>) -> Vec<u8>| {
        let copy = tempfile::tempdir().expect("dir");
        for (name, bytes) in e2e::tree_bytes(dir.path()) {
            let path = copy.path().join(&name);
            std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
            std::fs::write(&path, if name == rel { edit(bytes) } else { bytes }).expect("write");
        }
        let err = Dataset::open(copy.path()).expect_err("corrupt dataset");
        assert!(err.to_string().contains(rel), "error `{err}` should name {rel}");
        err
    };
    let truncate = |b: Vec<u8>| b[..b.len() / 2].to_vec();
    assert!(matches!(corrupt("data/chunk-000/file-001.parquet", &truncate), DatasetError::Parquet { .. }));
    assert!(matches!(corrupt("meta/episodes/chunk-000/file-000.parquet", &truncate), DatasetError::Parquet { .. }));
    corrupt("meta/info.json", &|b| {
        String::from_utf8(b).expect("utf8").replace("\"total_frames\": 45", "\"total_frames\": 44").into_bytes()
    });
    corrupt("meta/stats.json", &|b| {
        String::from_utf8(b).expect("utf8").replacen("\"mean\": [", "\"mean\": [1e999, ", 1).into_bytes()
    });
    corrupt("meta/info.json", &|b| b[..10].to_vec());
    let other_file = tempfile::tempdir().expect("dir");
    assert!(matches!(Dataset::open(other_file.path()), Err(DatasetError::NotADataset { .. })));
}

#[test]
fn frames_that_do_not_fit_the_spec_are_refused() {
    let dir = tempfile::tempdir().expect("dir");
    let spec = spec(DemoStyle::Human);
    let mut writer = DatasetWriter::open(dir.path(), spec.clone()).expect("open");
    let mut bad = recording(&spec, 0);
    bad.frames[1].tactile.pop();
    assert!(matches!(writer.push(bad, 0), Err(DatasetError::Frame(_))));
    let mut nan = recording(&spec, 0);
    nan.frames[0].state[2] = f32::NAN;
    assert!(matches!(writer.push(nan, 0), Err(DatasetError::Frame(_))));
    let mut with_action = recording(&spec, 0);
    with_action.frames[0].action = Some([0.0; 5]);
    assert!(matches!(writer.push(with_action, 0), Err(DatasetError::Frame(_))));
    assert!(matches!(writer.push(recording(&spec, 3), 0), Err(DatasetError::Frame(_))), "episodes come in order");
    writer.push(recording(&spec, 0), 0).expect("a good episode");
}
