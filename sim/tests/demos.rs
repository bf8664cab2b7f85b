//! The scripted demonstrators: grasps planned from geometry, yields, determinism, and teleop
//! actions that replay.
mod common;

use common::physics_only_env;
use scenarios::{DemoStyle, Embodiment, Object, Outcome, Phase, Task};
use sim::demo::{DemoOptions, record_demo, record_demo_with};

#[test]
fn grasps_are_planned_where_a_person_would_take_the_object() {
    let mut env = physics_only_env();
    for &object in Task::Grasp.objects() {
        env.reset(Task::Grasp, object, Embodiment::Robot, 0).expect("reset");
        let geometry = env.object_geometry().expect("geometry");
        let plan = geometry.plan_grasp(0.085).expect("a grasp");
        assert!(plan.width > 0.008 && plan.width < 0.065, "{object}: width {}", plan.width);
        // The closing direction is across the long axis.
        let (lo, hi) = geometry.bounds();
        let long_x = hi[0] - lo[0] >= hi[1] - lo[1];
        let across = if long_x { plan.closing_angle.sin().abs() } else { plan.closing_angle.cos().abs() };
        assert!(across > 0.99, "{object}: closes at {} rad", plan.closing_angle);
        match object {
            // The hammer by its handle, near the head (x from 0.06 to 0.09) but clear of it.
            Object::Hammer => assert!(plan.point[0] < 0.045 && plan.point[0] > 0.0 && plan.width < 0.03, "{plan:?}"),
            // The screwdriver by its handle (x < -0.015), not by the thin shaft.
            Object::Screwdriver => assert!(plan.point[0] < -0.015 && plan.width > 0.03, "{plan:?}"),
            _ => assert!(plan.point[0].abs() < 0.05, "{object}: {plan:?}"),
        }
    }
}

#[test]
fn grasp_demos_succeed_at_least_nine_times_in_ten_for_every_object_and_style() {
    let mut env = physics_only_env();
    for style in DemoStyle::ALL {
        for &object in Task::Grasp.objects() {
            let successes = (0..10)
                .filter(|&seed| {
                    record_demo(&mut env, Task::Grasp, object, *style, seed).expect("demo").outcome == Outcome::Success
                })
                .count();
            assert!(successes >= 9, "{style} {object}: {successes}/10");
        }
    }
}

#[test]
fn human_peg_in_hole_demos_succeed_at_least_nine_times_in_ten() {
    let mut env = physics_only_env();
    let successes = (0..10)
        .filter(|&seed| {
            record_demo(&mut env, Task::Peg, Object::Peg, DemoStyle::Human, seed).expect("demo").outcome
                == Outcome::Success
        })
        .count();
    assert!(successes >= 9, "human peg-in-hole: {successes}/10");
}

#[test]
fn human_demos_carry_no_actions_and_teleop_demos_carry_one_per_frame() {
    let mut env = physics_only_env();
    let human = record_demo(&mut env, Task::Grasp, Object::Banana, DemoStyle::Human, 3).expect("human");
    assert!(human.frames.iter().all(|f| f.action.is_none()));
    let teleop = record_demo(&mut env, Task::Grasp, Object::Banana, DemoStyle::Teleop, 3).expect("teleop");
    assert!(teleop.frames.iter().all(|f| f.action.is_some()));
    for demo in [&human, &teleop] {
        let phases: Vec<Phase> = demo.frames.iter().map(|f| f.phase).collect();
        assert_eq!(phases.first(), Some(&Phase::PreGrasp));
        assert!(phases.contains(&Phase::Grasp));
        assert_eq!(phases.last(), Some(&Phase::PostGrasp));
        assert!(phases.windows(2).all(|w| w[0] <= w[1]), "phases run in order");
    }
}

#[test]
fn the_same_seed_gives_the_same_demo_and_seeds_differ() {
    let mut env = physics_only_env();
    let a = record_demo(&mut env, Task::Grasp, Object::Lego, DemoStyle::Human, 8).expect("a");
    let b = record_demo(&mut env, Task::Grasp, Object::Lego, DemoStyle::Human, 8).expect("b");
    let c = record_demo(&mut env, Task::Grasp, Object::Lego, DemoStyle::Human, 9).expect("c");
    let proprio =
        |d: &sim::demo::DemoEpisode| d.frames.iter().map(|f| f.observation.proprio.to_array()).collect::<Vec<_>>();
    assert_eq!(proprio(&a), proprio(&b));
    assert_ne!(proprio(&a), proprio(&c));
}

#[test]
fn teleop_actions_replayed_open_loop_reproduce_the_success() {
    let mut env = physics_only_env();
    let scenes = Task::Grasp.objects().iter().map(|&o| (Task::Grasp, o)).chain([(Task::Peg, Object::Peg)]);
    for (task, object) in scenes {
        let demo = record_demo(&mut env, task, object, DemoStyle::Teleop, 5).expect("demo");
        assert_eq!(demo.outcome, Outcome::Success, "{object}");
        env.reset(task, object, Embodiment::Robot, 5).expect("reset");
        let mut outcome = Outcome::Running;
        for frame in &demo.frames {
            // The recorded privileged state is the scene's at that frame: the object's frame and
            // the hole's centre (zero in grasp scenes).
            let ([x, y, z], yaw) = env.object_frame().expect("object");
            let hole = env.fixture().expect("fixture").map_or([0.0, 0.0], |(c, _, _)| [c[0], c[1]]);
            assert_eq!(frame.environment_state, [x, y, z, yaw, hole[0], hole[1]], "{object}");
            assert_eq!(task == Task::Peg, hole != [0.0, 0.0], "{object}: hole {hole:?}");
            let (_, info) = env.step(&frame.action.expect("teleop action")).expect("step");
            outcome = info.outcome;
        }
        assert_eq!(outcome, Outcome::Success, "{object}: replay ended {outcome:?}");
    }
}

#[test]
fn teleop_operators_hold_still_at_the_grasp_before_closing() {
    let mut env = physics_only_env();
    for &object in Task::Grasp.objects() {
        for seed in 0..3 {
            let demo = record_demo(&mut env, Task::Grasp, object, DemoStyle::Teleop, seed).expect("demo");
            let actions: Vec<_> = demo.frames.iter().map(|f| f.action.expect("teleop action")).collect();
            let close = actions.iter().position(|a| a.gripper > 0.5).expect("a closing");
            // The step before the closing commands no movement with the fingers still open.
            let held = actions[close - 1];
            let movement = (held.dx.powi(2) + held.dy.powi(2) + held.dz.powi(2)).sqrt();
            assert!(
                held.gripper < 0.5 && movement < 1e-9 && held.dyaw.abs() < 1e-9,
                "{object} seed {seed}: {held:?} before closing"
            );
        }
    }
}

#[test]
fn retried_grasps_close_open_and_close_again_and_still_succeed() {
    let mut env = physics_only_env();
    let always = DemoOptions { retry_share: 1.0 };
    for &object in Task::Grasp.objects() {
        for style in [DemoStyle::Teleop, DemoStyle::Human] {
            let demo = record_demo_with(&mut env, Task::Grasp, object, style, 4, always).expect("demo");
            assert_eq!((demo.outcome, demo.retries), (Outcome::Success, 1), "{object} {style}");
            // The phases: the missed closing is a grasp, the re-alignment a pre-grasp again.
            let phases: Vec<Phase> = demo.frames.iter().map(|f| f.phase).collect();
            let runs = phases.windows(2).filter(|w| w[0] != w[1]).count();
            assert_eq!(runs, 4, "{object} {style}: pre, grasp, pre, grasp, post: {phases:?}");
            if style == DemoStyle::Teleop {
                // The recorded gripper command closes, opens and closes again.
                let closure: Vec<f64> = demo.frames.iter().map(|f| f.action.expect("action").gripper).collect();
                let first_close = closure.iter().position(|&g| g > 0.5).expect("a closing");
                let reopen = first_close + closure[first_close..].iter().position(|&g| g < 0.5).expect("an opening");
                assert!(closure[reopen..].iter().any(|&g| g > 0.5), "{object}: closes again after re-opening");
            }
        }
    }
    // Without retries the demonstrator's random stream is untouched: the same episode as before.
    let plain = record_demo(&mut env, Task::Grasp, Object::Lego, DemoStyle::Teleop, 4).expect("plain");
    let none = record_demo_with(&mut env, Task::Grasp, Object::Lego, DemoStyle::Teleop, 4, DemoOptions::default())
        .expect("none");
    assert_eq!(plain.retries, 0);
    assert_eq!(
        plain.frames.iter().map(|f| f.action).collect::<Vec<_>>(),
        none.frames.iter().map(|f| f.action).collect::<Vec<_>>()
    );
    let err =
        record_demo_with(&mut env, Task::Grasp, Object::Lego, DemoStyle::Teleop, 4, DemoOptions { retry_share: 1.5 })
            .expect_err("a share above 1");
    assert!(err.to_string().contains("retry share 1.5"), "{err}");
}
