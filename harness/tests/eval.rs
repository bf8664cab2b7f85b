//! `harness eval` on a policy trained for two steps: its traces hold every control step of the
//! trials asked for, as `trials.csv` counts them.

/// A trace's columns, as a user reads them: `read_csv` checks the header against these fields.
#[derive(Debug, serde::Deserialize)]
#[allow(dead_code)]
struct TraceStep {
    step: usize,
    tcp_x: f64,
    tcp_y: f64,
    tcp_z: f64,
    tcp_yaw: f64,
    opening: f64,
    object_x: f64,
    object_y: f64,
    object_z: f64,
    object_yaw: f64,
    hole_x: f64,
    hole_y: f64,
    action_dx: f64,
    action_dy: f64,
    action_dz: f64,
    action_dyaw: f64,
    action_gripper: f64,
    tactile_load: f64,
}

#[derive(Debug, serde::Deserialize)]
#[allow(dead_code)]
struct Trial {
    trial: u64,
    seed: u64,
    success: u8,
    steps: usize,
    failure: String,
}

/// Runs a harness command in this process, as `harness::run` parses the command line.
fn harness(args: &[&str]) {
    harness::run(std::iter::once("harness").chain(args.iter().copied())).unwrap_or_else(|e| panic!("{e:#}"));
}

#[test]
fn traces_record_every_step_of_the_first_trials() {
    let tmp = tempfile::tempdir().expect("dir");
    let dir = tmp.path();
    let path = |name: &str| dir.join(name).to_str().expect("a UTF-8 temporary path").to_owned();
    let (demos, policy, eval) = (path("demos"), path("policy"), path("eval"));
    let make_demos = ["demos", "--style", "teleop", "--objects", "eggplant", "--per-object", "2", "--image-size", "16"];
    harness(&[&make_demos[..], &["--out", &demos]].concat());
    let train = ["train", "--encoder", "state", "--demos", "1", "--val-episodes", "1", "--steps", "2"];
    harness(&[&train[..], &["--data", &demos, "--out", &policy]].concat());
    let evaluate = ["eval", "--trials", "2", "--gifs", "0", "--traces", "1"];
    harness(&[&evaluate[..], &["--policy", &policy, "--out", &eval]].concat());
    let trials: Vec<Trial> =
        scenarios::read_csv(&dir.join("eval/trials.csv")).expect("trials.csv").into_iter().map(|(_, t)| t).collect();
    let trace: Vec<TraceStep> = scenarios::read_csv(&dir.join("eval/traces/trial_0.csv"))
        .expect("trial 0's trace")
        .into_iter()
        .map(|(_, s)| s)
        .collect();
    assert!(!dir.join("eval/traces/trial_1.csv").exists(), "only the first trial is traced");
    assert_eq!(trace.len(), trials[0].steps, "one row a control step");
    assert!(trace.iter().enumerate().all(|(i, s)| s.step == i));
    let first = &trace[0];
    // The eggplant lies on the table below the TCP, and a grasp scene has no hole.
    assert!(first.object_z > 0.0 && first.object_z < first.tcp_z, "{first:?}");
    assert_eq!((first.hole_x, first.hole_y), (0.0, 0.0));
    assert!(trace.iter().all(|s| s.action_dx.abs() <= 0.025 && (0.0..=1.0).contains(&s.action_gripper)));
}
