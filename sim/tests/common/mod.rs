//! Helpers shared by the simulator's integration tests.
#![allow(dead_code)]

use scenarios::{Action, Embodiment, Object, Task};
use sim::{Env, Observation, SimConfig};

pub fn env() -> Env {
    Env::new(SimConfig::default()).expect("default config is valid")
}

pub fn physics_only_env() -> Env {
    Env::new(SimConfig { render: false, ..SimConfig::default() }).expect("valid config")
}

/// Steps `action` `n` times and returns the last observation.
pub fn repeat(env: &mut Env, action: Action, n: usize) -> Observation {
    let mut last = None;
    for _ in 0..n {
        let (obs, info) = env.step(&action).expect("step");
        assert!(!info.outcome.is_done(), "episode ended early: {:?}", info.outcome);
        last = Some(obs);
    }
    last.expect("n > 0")
}

/// Resets a grasp scene, puts the object straight under the end-effector, aligned with the
/// gripper so that the fingers close across it, and lowers the fingertips to `height` metres.
pub fn object_between_fingers(env: &mut Env, object: Object, embodiment: Embodiment, height: f64) -> Observation {
    let obs = env.reset(Task::Grasp, object, embodiment, 7).expect("reset");
    let [x, y, _] = obs.proprio.position;
    let (com, _) = env.object_pose().expect("pose");
    env.set_object_pose([x, y, com[2]], obs.proprio.yaw).expect("place object");
    let mut obs = obs;
    for _ in 0..20 {
        let dz = height - obs.proprio.position[2];
        if dz.abs() < 0.002 {
            break;
        }
        obs = env.step(&Action { dz, ..Action::default() }).expect("step").0;
    }
    repeat(env, Action::default(), 3)
}
