//! The peg-in-hole fixture's chamfer: a peg held square and pressed down a little off the hole's
//! axis is guided in; one pressed down beyond the chamfer rests on the rim.

mod common;

use common::physics_only_env;
use scenarios::{Action, Embodiment, Object, Outcome, Task, TaskMeasurement};
use sim::{Env, StepInfo};

/// How far above the peg's centre the fingers take it, metres (as the demonstrator does).
const GRASP_ABOVE_CENTRE: f64 = 0.016;
/// Half the peg's side, metres.
const PEG_HALF: f64 = 0.015;
/// Height of the peg's bottom above the fixture's top when it arrives over the hole, metres.
const APPROACH_CLEARANCE: f64 = 0.005;
/// How deep below the fixture's top the peg is pressed, metres (the demonstrator's target).
const PRESS_DEPTH: f64 = 0.016;

/// Steps towards `goal` (TCP x, y, z in metres) until within a millimetre, at most `n` steps.
/// Returns the last step's information.
fn move_to(env: &mut Env, goal: [f64; 3], gripper: f64, n: usize) -> StepInfo {
    let mut last = None;
    for _ in 0..n {
        let tcp = env.observe().expect("observe").proprio.position;
        let [dx, dy, dz] = [0, 1, 2].map(|i| goal[i] - tcp[i]);
        let (_, info) = env.step(&Action { dx, dy, dz, dyaw: 0.0, gripper }).expect("step");
        let (done, arrived) = (info.outcome.is_done(), dx.hypot(dy).hypot(dz) < 0.001);
        last = Some(info);
        if done || arrived {
            break;
        }
    }
    last.expect("n > 0")
}

/// Picks the peg up square to the fixture, carries it over the hole `offset` metres off its axis
/// along x, and presses it down as the demonstrator does, to 16 mm below the fixture's top.
/// Returns the outcome and the peg's depth below the fixture's top, metres.
fn press_down_off_axis(offset: f64) -> (Outcome, f64) {
    let mut env = physics_only_env();
    let obs = env.reset(Task::Peg, Object::Peg, Embodiment::Robot, 3).expect("reset");
    let (hole, _, top_z) = env.fixture().expect("fixture").expect("a peg scene has one");
    // Square the gripper and the peg to the world, which the fixture's walls are aligned with.
    let yaw = obs.proprio.yaw;
    for _ in 0..4 {
        env.step(&Action { dyaw: -yaw / 4.0, ..Action::default() }).expect("turn");
    }
    let (peg, _) = env.object_pose().expect("pose");
    let [x, y] = [peg[0], peg[1]];
    env.set_object_pose([x, y, peg[2]], 0.0).expect("turn the peg square");
    move_to(&mut env, [x, y, 0.08], 0.0, 20);
    move_to(&mut env, [x, y, peg[2] + GRASP_ABOVE_CENTRE], 0.0, 20);
    for _ in 0..5 {
        env.step(&Action { gripper: 1.0, ..Action::default() }).expect("close");
    }
    move_to(&mut env, [x, y, 0.12], 1.0, 20);
    // Where the peg hangs from the TCP, once lifted.
    let tcp = env.observe().expect("observe").proprio.position;
    let (peg, _) = env.object_pose().expect("pose");
    let hold = [peg[0] - tcp[0], peg[1] - tcp[1], tcp[2] - peg[2]];
    let above = [hole[0] + offset - hold[0], hole[1] - hold[1], top_z + APPROACH_CLEARANCE + PEG_HALF + hold[2]];
    move_to(&mut env, above, 1.0, 30);
    // Down in 2 mm steps to 16 mm below the top, with the demonstrator's lighter insertion grip,
    // then pressing there, until the episode's success predicate (in the hole, held) says so.
    let deepest = above[2] - APPROACH_CLEARANCE - PRESS_DEPTH;
    let goals = (1..=10).map(|k| above[2] + (deepest - above[2]) * f64::from(k) / 10.0).chain([deepest; 10]);
    let mut info = None;
    for z in goals {
        let step = move_to(&mut env, [above[0], above[1], z], 0.9, 1);
        let done = step.outcome.is_done();
        info = Some(step);
        if done {
            break;
        }
    }
    let info = info.expect("stepped");
    match info.measurement {
        TaskMeasurement::Peg { depth, .. } => (info.outcome, depth),
        other => panic!("a peg scene measured {other:?}"),
    }
}

#[test]
fn a_peg_pressed_down_onto_the_chamfer_slides_into_the_hole() {
    // 8 mm off: beyond the 2.5 mm clearance, where the flat-topped fixture stopped the peg on its
    // top (4 mm deep at most), and within the chamfer's 12.5 mm.
    for offset in [0.0, 0.008, 0.012] {
        let (outcome, depth) = press_down_off_axis(offset);
        assert_eq!(outcome, Outcome::Success, "{offset} m off the axis: the peg went {depth} m deep");
        assert!(depth >= 0.01, "{offset} m off the axis: the peg went only {depth} m deep");
    }
}

#[test]
fn a_peg_pressed_down_beyond_the_chamfer_rests_on_the_rim() {
    let (outcome, depth) = press_down_off_axis(0.016);
    assert_eq!(outcome, Outcome::Running, "16 mm off the axis the peg went {depth} m deep");
    assert!(depth < 0.005, "16 mm off the axis the peg went {depth} m deep");
}
