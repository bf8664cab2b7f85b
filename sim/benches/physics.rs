//! Simulator throughput on the grasp scene (robot, eggplant), on one thread:
//! - physics steps/s of a bare `mj_step` loop, with the same MJCF stepped by MuJoCo's Python
//!   bindings in the same run (`scripts/bench_mujoco_python.py`, when `import mujoco` works);
//! - environment control steps/s (50 physics substeps + tactile + proprioception), without and
//!   with rendering the three cameras at 64x64.
//!
//! Run: `cargo bench -p sim --bench physics`. Medians of a few repeats are reported.

use mujoco_rs::prelude::*;
use scenarios::{Action, Embodiment, Object, Task};
use sim::{Env, SceneKey, SimConfig, compose_scene};
use std::hint::black_box;
use std::process::Command;
use std::time::Instant;

const PHYSICS_STEPS: usize = 20_000;
// Within one episode: a grasp episode times out after 120 steps.
const CONTROL_STEPS: usize = 100;
const REPEATS: usize = 5;

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn bare_mj_step(model: &MjModel) -> f64 {
    median(
        (0..REPEATS)
            .map(|_| {
                let mut data = MjData::new(model);
                let start = Instant::now();
                for _ in 0..PHYSICS_STEPS {
                    data.step();
                }
                black_box(data.qpos()[0]);
                PHYSICS_STEPS as f64 / start.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn python_mj_step(scene_xml: &std::path::Path) -> Option<f64> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/bench_mujoco_python.py");
    let output = Command::new("python3")
        .args([script, &scene_xml.to_string_lossy(), &PHYSICS_STEPS.to_string(), &REPEATS.to_string()])
        .output()
        .ok()?;
    if !output.status.success() {
        eprintln!("python peer skipped: {}", String::from_utf8_lossy(&output.stderr).lines().last().unwrap_or(""));
        return None;
    }
    let rates = String::from_utf8_lossy(&output.stdout)
        .lines()
        .filter_map(|line| line.strip_prefix("steps_per_second ")?.parse().ok())
        .collect::<Vec<f64>>();
    (!rates.is_empty()).then(|| median(rates))
}

fn control_steps(render: bool) -> f64 {
    let mut env = Env::new(SimConfig { render, ..SimConfig::default() }).expect("config");
    median(
        (0..REPEATS)
            .map(|seed| {
                env.reset(Task::Grasp, Object::Eggplant, Embodiment::Robot, seed as u64).expect("reset");
                let start = Instant::now();
                for i in 0..CONTROL_STEPS {
                    let sway = if (i / 10) % 2 == 0 { 0.01 } else { -0.01 };
                    let (obs, _) = env.step(&Action { dx: sway, dy: -sway, ..Action::default() }).expect("step");
                    black_box(obs);
                }
                CONTROL_STEPS as f64 / start.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn main() {
    let config = SimConfig::default();
    let key = SceneKey::new(Task::Grasp, Object::Eggplant, Embodiment::Robot).expect("scene");
    let files = compose_scene(&config, key).expect("compose");
    let model = files.load(None).expect("load");
    let dir = tempfile::tempdir().expect("temp dir");
    let scene_xml = files.write_to(dir.path()).expect("write scene");

    println!(
        "scene {key}: nq {} nv {} ngeom {} nsensor {}",
        model.ffi().nq,
        model.ffi().nv,
        model.ffi().ngeom,
        model.ffi().nsensor
    );
    let ours = bare_mj_step(&model);
    println!("bare mj_step, Rust (mujoco-rs):  {ours:>10.0} steps/s");
    match python_mj_step(&scene_xml) {
        Some(python) => {
            println!("bare mj_step, Python (mujoco):   {python:>10.0} steps/s");
            println!("ratio Rust / Python:             {:>10.2}", ours / python);
        }
        None => println!("bare mj_step, Python: not measured (pip install mujoco==3.17.0)"),
    }
    let physics_only = control_steps(false);
    println!("env control steps, no rendering: {physics_only:>10.1} steps/s ({:.3} ms/step)", 1e3 / physics_only);
    let rendered = control_steps(true);
    println!("env control steps, 3 x 64x64:    {rendered:>10.1} steps/s ({:.3} ms/step)", 1e3 / rendered);
}
