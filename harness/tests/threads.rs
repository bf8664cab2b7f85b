//! Commands that spread work over threads finish whatever rayon's pool size: the binary runs its
//! command on one of rayon's workers, and threads beside it that split their products with rayon
//! once waited forever when that worker was the only one.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn harness(args: &[&str], dir: &Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_harness"));
    cmd.args(args).current_dir(dir).env("CANDLE_NUM_THREADS", "1").stdout(Stdio::null()).stderr(Stdio::piped());
    cmd
}

fn succeeds(mut cmd: Command) {
    let output = cmd.output().expect("run harness");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
}

#[test]
fn evaluation_on_two_threads_finishes_with_a_one_thread_rayon_pool() {
    let tmp = tempfile::tempdir().expect("dir");
    let dir = tmp.path();
    // A frozen encoder on 64 px views: large enough that its kernels split over rayon's pool.
    let demos = ["demos", "--style", "teleop", "--objects", "eggplant", "--per-object", "2", "--image-size", "64"];
    succeeds(harness(&[&demos[..], &["--out", "demos"]].concat(), dir));
    let pretrain = ["pretrain", "--method", "jif", "--data", "demos", "--no-tactile", "--steps", "2", "--batch", "4"];
    succeeds(harness(&[&pretrain[..], &["--out", "encoder"]].concat(), dir));
    let train = ["train", "--encoder", "encoder", "--data", "demos", "--demos", "1", "--val-episodes", "1"];
    succeeds(harness(&[&train[..], &["--no-tactile", "--steps", "2", "--out", "policy"]].concat(), dir));
    let eval = ["eval", "--policy", "policy", "--trials", "2", "--gifs", "0", "--threads", "2", "--out", "eval"];
    let mut child = harness(&eval, dir).env("RAYON_NUM_THREADS", "1").spawn().expect("spawn");
    let deadline = Instant::now() + Duration::from_secs(120);
    while child.try_wait().expect("wait").is_none() {
        if Instant::now() > deadline {
            child.kill().expect("kill");
            panic!("harness eval --threads 2 under RAYON_NUM_THREADS=1 did not finish in 120 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let output = child.wait_with_output().expect("output");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let trials = std::fs::read_to_string(dir.join("eval/trials.csv")).expect("trials.csv");
    assert_eq!(trials.lines().count(), 3, "a header and two trials: {trials}");
}
