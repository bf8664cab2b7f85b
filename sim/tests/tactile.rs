mod common;

use common::{object_between_fingers, physics_only_env, repeat};
use scenarios::{Action, Embodiment, Object, Task};

fn squeeze(gripper: f64) -> Action {
    Action { gripper, ..Action::default() }
}

#[test]
fn tactile_is_zero_in_free_air_even_with_the_gripper_closed() {
    let mut env = physics_only_env();
    for embodiment in Embodiment::ALL {
        let obs = env.reset(Task::Grasp, Object::Eggplant, *embodiment, 3).expect("reset");
        assert_eq!(obs.tactile.sums(), [0.0, 0.0], "{embodiment}: open in free air");
        let obs = repeat(&mut env, squeeze(1.0), 5);
        assert_eq!(obs.tactile.sums(), [0.0, 0.0], "{embodiment}: closed in free air");
        assert_eq!(obs.tactile.left.len(), 16);
    }
}

#[test]
fn both_pads_read_contact_rising_with_closing_force() {
    let mut env = physics_only_env();
    for embodiment in Embodiment::ALL {
        let obs = object_between_fingers(&mut env, Object::Eggplant, *embodiment, 0.03);
        assert_eq!(obs.tactile.sums(), [0.0, 0.0], "{embodiment}: open fingers around the object");
        let light = repeat(&mut env, squeeze(0.6), 8).tactile.sums();
        let firm = repeat(&mut env, squeeze(1.0), 8).tactile.sums();
        eprintln!("{embodiment}: light {light:?} firm {firm:?}");
        for finger in 0..2 {
            assert!(light[finger] > 0.1, "{embodiment}: finger {finger} reads {light:?} on a light grasp");
            assert!(firm[finger] > 1.5 * light[finger], "{embodiment}: finger {finger}: {firm:?} vs {light:?}");
        }
    }
}

#[test]
fn a_centred_firm_grasp_lifts_every_object_to_success() {
    let mut env = physics_only_env();
    for embodiment in Embodiment::ALL {
        for &object in Task::Grasp.objects() {
            object_between_fingers(&mut env, object, *embodiment, 0.022);
            repeat(&mut env, squeeze(1.0), 5);
            let lift = Action { dz: 0.025, gripper: 1.0, ..Action::default() };
            let mut outcome = None;
            for _ in 0..30 {
                let (_, info) = env.step(&lift).expect("step");
                if info.outcome.is_done() {
                    outcome = Some(info.outcome);
                    break;
                }
            }
            assert_eq!(outcome, Some(scenarios::Outcome::Success), "{embodiment} lifting the {object}");
        }
    }
}
