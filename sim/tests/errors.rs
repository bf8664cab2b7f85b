//! Every bad input gets its typed error, never a panic.
mod common;

use common::physics_only_env;
use scenarios::{Action, ActionError, Embodiment, NameError, Object, Task};
use sim::{Env, SimConfig, SimError};
use std::path::Path;

/// A copy of the shipped assets in a temporary folder, with `edit` applied to one file.
fn assets_with(file: &str, edit: impl Fn(String) -> String) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temp dir");
    let shipped = SimConfig::default().assets_dir;
    for sub in ["", "embodiments", "objects"] {
        std::fs::create_dir_all(dir.path().join(sub)).expect("mkdir");
        for entry in std::fs::read_dir(shipped.join(sub)).expect("read assets") {
            let path = entry.expect("entry").path();
            if path.is_file() {
                let name = Path::new(sub).join(path.file_name().expect("file name"));
                let mut text = std::fs::read_to_string(&path).expect("read");
                if name == Path::new(file) {
                    text = edit(text);
                }
                std::fs::write(dir.path().join(name), text).expect("write");
            }
        }
    }
    dir
}

fn env_on(assets: &Path) -> Env {
    Env::new(SimConfig { assets_dir: assets.to_owned(), render: false, ..SimConfig::default() }).expect("config")
}

#[test]
fn a_missing_assets_folder_names_the_file() {
    let mut env = env_on(Path::new("/nonexistent/assets"));
    let err = env.reset(Task::Grasp, Object::Eggplant, Embodiment::Robot, 0).expect_err("no assets");
    assert!(matches!(&err, SimError::Asset { path, .. } if path.ends_with("common.xml")), "{err}");
}

#[test]
fn malformed_mjcf_is_reported_with_the_parser_message() {
    let assets = assets_with("objects/banana.xml", |text| text.replace("</body>", "</bdy>"));
    let mut env = env_on(assets.path());
    let err = env.reset(Task::Grasp, Object::Banana, Embodiment::Robot, 0).expect_err("broken XML");
    match &err {
        SimError::Mjcf { scene, message } => {
            assert_eq!(scene, "grasp/banana/robot");
            assert!(!message.is_empty());
        }
        other => panic!("expected an MJCF error, got {other}"),
    }
    // The other scenes, which do not include the broken file, still load.
    env.reset(Task::Grasp, Object::Lego, Embodiment::Robot, 0).expect("lego is intact");
}

#[test]
fn mjcf_without_a_required_camera_names_it() {
    let assets = assets_with("embodiments/human.xml", |text| text.replace("name=\"wrist\"", "name=\"wrist_cam\""));
    let mut env = env_on(assets.path());
    let err = env.reset(Task::Grasp, Object::Eggplant, Embodiment::Human, 0).expect_err("no wrist camera");
    assert!(matches!(&err, SimError::MissingElement { kind: "camera", name, .. } if name == "wrist"), "{err}");
}

#[test]
fn unknown_names_and_mismatched_objects_are_refused() {
    let mut env = physics_only_env();
    let err = env.reset(Task::Peg, Object::Hammer, Embodiment::Robot, 0).expect_err("hammer in peg");
    assert!(matches!(err, SimError::Name(NameError::ObjectNotInTask { .. })), "{err}");
    assert!(matches!("apple".parse::<Object>(), Err(NameError::Unknown { kind: "object", .. })));

    let mut env = common::env();
    env.reset(Task::Grasp, Object::Eggplant, Embodiment::Robot, 0).expect("reset");
    let err = env.render_camera("top_down").expect_err("no such camera");
    assert!(matches!(&err, SimError::Name(NameError::Unknown { kind: "camera", given, .. }) if given == "top_down"));
    assert_eq!(env.render_camera("wrist").expect("wrist").width, 64);
}

#[test]
fn bad_actions_are_refused_before_anything_moves() {
    let mut env = physics_only_env();
    assert!(matches!(env.step(&Action::default()), Err(SimError::NotReset)));
    let before = env.reset(Task::Grasp, Object::Eggplant, Embodiment::Robot, 0).expect("reset");
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let err = env.step(&Action { dyaw: bad, ..Action::default() }).expect_err("non-finite");
        assert!(matches!(err, SimError::Action(ActionError::NotFinite { index: 3, .. })), "{err}");
    }
    assert_eq!(env.observe().expect("observe"), before, "refused actions left the state alone");
    assert!(matches!(Action::from_slice(&[0.0; 6]), Err(ActionError::WrongLength { expected: 5, got: 6 })));
}

#[test]
fn bad_configuration_is_refused_up_front() {
    for config in [
        SimConfig { image_width: 0, ..SimConfig::default() },
        SimConfig { image_height: 4096, ..SimConfig::default() },
        SimConfig { settle_time: f64::NAN, ..SimConfig::default() },
        SimConfig { timestep: Some(-0.001), ..SimConfig::default() },
    ] {
        assert!(matches!(Env::new(config), Err(SimError::Config(_))));
    }
}

#[test]
fn an_unstable_simulation_ends_the_episode_flagged_and_is_not_reset() {
    // Explicit Euler at 20 ms cannot integrate the stiff, damped position servos: it diverges.
    let assets = assets_with("common.xml", |text| {
        text.replace(r#"timestep="0.002" integrator="implicitfast""#, r#"timestep="0.02" integrator="Euler""#)
    });
    let config = SimConfig { settle_time: 0.0, ..SimConfig::default() };
    let mut env =
        Env::new(SimConfig { assets_dir: assets.path().to_owned(), render: false, ..config }).expect("config");
    env.reset(Task::Grasp, Object::Hammer, Embodiment::Robot, 0).expect("reset");
    let mut outcome = None;
    for _ in 0..20 {
        let (_, info) = env.step(&Action { dx: 0.025, dz: -0.025, ..Action::default() }).expect("step");
        if info.outcome.is_done() {
            outcome = Some(info.outcome);
            break;
        }
    }
    assert_eq!(outcome, Some(scenarios::Outcome::Failure(scenarios::FailureReason::SimUnstable)));
    let err = env.step(&Action::default()).expect_err("the episode is over");
    assert!(matches!(err, SimError::EpisodeOver(_)), "{err}");
    // Nothing reset the data behind our back: the clock ran on and MuJoCo's warning is kept.
    let data = env.data().expect("data");
    assert!(data.time() > 0.0);
    assert!(data.warning().iter().any(|w| w.number > 0), "MuJoCo's warning counters are kept");
}
