mod common;

use common::env;
use scenarios::{Action, CameraName, Embodiment, Outcome, Task};

fn every_scene() -> impl Iterator<Item = (Task, scenarios::Object, Embodiment)> {
    Task::ALL.iter().flat_map(|&task| {
        task.objects()
            .iter()
            .flat_map(move |&object| Embodiment::ALL.iter().map(move |&embodiment| (task, object, embodiment)))
    })
}

#[test]
fn every_task_object_and_embodiment_loads_and_steps() {
    let mut env = env();
    let mut scenes = 0;
    for (task, object, embodiment) in every_scene() {
        let obs = env.reset(task, object, embodiment, 11).expect("reset");
        assert_eq!(obs.images.len(), 3);
        assert!(obs.images.iter().all(|i| (i.width, i.height, i.pixels.len()) == (64, 64, 64 * 64 * 3)));
        let start = obs.proprio.position;
        let mut last = obs;
        for _ in 0..3 {
            let (obs, info) = env.step(&Action { dx: 0.01, dz: -0.01, ..Action::default() }).expect("step");
            assert_eq!(info.outcome, Outcome::Running, "{task}/{object}/{embodiment}");
            last = obs;
        }
        let moved = last.proprio.position;
        assert!((moved[0] - start[0] - 0.03).abs() < 0.01, "x moved {} -> {}", start[0], moved[0]);
        assert!((moved[2] - start[2] + 0.03).abs() < 0.01, "z moved {} -> {}", start[2], moved[2]);
        scenes += 1;
    }
    assert_eq!(scenes, 12, "5 grasp objects and the peg, each with both embodiments");
}

#[test]
fn every_camera_sees_the_object_and_the_three_views_differ() {
    let mut env = env();
    for (task, object, embodiment) in every_scene() {
        let scene = format!("{task}/{object}/{embodiment}");
        let with_object = env.reset(task, object, embodiment, 5).expect("reset").images;
        for (i, a) in with_object.iter().enumerate() {
            for b in &with_object[i + 1..] {
                let differing = a.pixels_differing_from(b, 30);
                assert!(differing > 64 * 64 / 20, "{scene}: two views differ in only {differing} pixels");
            }
        }
        env.set_object_pose([3.0, 3.0, 0.5], 0.0).expect("move the object out of sight");
        let without_object = env.render_views(64, 64).expect("render");
        for ((camera, with), without) in CameraName::ALL.iter().zip(&with_object).zip(&without_object) {
            let object_pixels = with.pixels_differing_from(without, 20);
            assert!(
                object_pixels >= 12,
                "{scene}: the {} camera sees only {object_pixels} object pixels",
                camera.name()
            );
        }
    }
}

#[test]
fn the_same_seed_gives_identical_observation_bytes() {
    let run = |seed| {
        let mut env = env();
        let mut observations =
            vec![env.reset(Task::Grasp, scenarios::Object::Banana, Embodiment::Robot, seed).expect("reset")];
        for step in 0..4 {
            let action = Action { dy: 0.01, dyaw: 0.1, gripper: step as f64 / 4.0, ..Action::default() };
            observations.push(env.step(&action).expect("step").0);
        }
        let pose = env.object_pose().expect("pose");
        (observations, pose)
    };
    let (a, pose_a) = run(42);
    let (b, pose_b) = run(42);
    assert_eq!(a, b, "images, tactile and proprioception are bit-identical");
    assert_eq!(pose_a, pose_b);
    let (c, pose_c) = run(43);
    assert_ne!(pose_a.0, pose_c.0, "another seed places the object elsewhere");
    assert_ne!(pose_a.1, pose_c.1);
    assert_ne!(a[0].images, c[0].images);
}

#[test]
fn resets_place_objects_across_the_workspace_with_any_yaw() {
    let mut env = common::physics_only_env();
    let mut xs = Vec::new();
    let mut yaws = Vec::new();
    for seed in 0..40 {
        env.reset(Task::Grasp, scenarios::Object::Lego, Embodiment::Robot, seed).expect("reset");
        let (com, yaw) = env.object_pose().expect("pose");
        assert!(com[0].abs() < 0.1 && com[1].abs() < 0.1, "seed {seed}: {com:?} is on the workspace");
        assert!(com[2] > 0.0 && com[2] < 0.03, "seed {seed}: the brick rests on the table, z = {}", com[2]);
        xs.push(com[0]);
        yaws.push(yaw);
    }
    let spread = |v: &[f64]| v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread(&xs) > 0.1, "x spread {}", spread(&xs));
    assert!(spread(&yaws) > 5.0, "yaw spread {}", spread(&yaws));
}

/// Steps towards `target` (TCP x, y, z in metres) with the gripper at `gripper` until within 2 mm.
fn drive_to(env: &mut sim::Env, target: [f64; 3], gripper: f64) {
    for _ in 0..60 {
        let at = env.observe().expect("observe").proprio.position;
        let [dx, dy, dz] = [0, 1, 2].map(|i| target[i] - at[i]);
        if dx.abs().max(dy.abs()).max(dz.abs()) < 0.002 {
            return;
        }
        env.step(&Action { dx, dy, dz, gripper, ..Action::default() }).expect("step");
    }
}

#[test]
fn a_pushed_object_comes_to_rest_on_the_table() {
    // A frictionless roll carried a nudged screwdriver off the table; real objects stop.
    let mut env = common::physics_only_env();
    for &object in Task::Grasp.objects() {
        env.reset(Task::Grasp, object, Embodiment::Robot, 3).expect("reset");
        let (com, yaw) = env.object_pose().expect("pose");
        // Across the object's long axis, through its centre of mass, fingertips 4 mm above the table.
        let across = [-yaw.sin(), yaw.cos()];
        let from = |d: f64| [com[0] - d * across[0], com[1] - d * across[1]];
        let [x, y] = from(0.09);
        drive_to(&mut env, [x, y, 0.1], 1.0);
        drive_to(&mut env, [x, y, 0.022], 1.0);
        let [x, y] = from(-0.03);
        drive_to(&mut env, [x, y, 0.022], 1.0);
        drive_to(&mut env, [x, y, 0.15], 1.0);
        let (pushed, _) = env.object_pose().expect("pose");
        common::repeat(&mut env, Action { gripper: 1.0, ..Action::default() }, 20);
        let (rest, _) = env.object_pose().expect("pose");
        let distance = |a: [f64; 3], b: [f64; 3]| (a[0] - b[0]).hypot(a[1] - b[1]);
        assert!(distance(pushed, com) > 0.01, "{object}: the push moved it only {:.3} m", distance(pushed, com));
        assert!(
            distance(rest, pushed) < 0.01,
            "{object}: rolled on {:.3} m in the two seconds after the push, to {rest:?}",
            distance(rest, pushed)
        );
    }
}
