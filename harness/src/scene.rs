//! `harness scene`: look at a scene as the policy and as a person would.

use anyhow::{Context, Result};
use clap::Args;
use scenarios::{CameraName, Embodiment, Object, Task};
use serde::Serialize;
use sim::{Env, Proprio, SimConfig, TactileReading};
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct SceneArgs {
    /// grasp or peg.
    #[arg(long, default_value = "grasp")]
    task: Task,
    /// The object (grasp: eggplant, banana, lego, screwdriver, hammer; peg: peg). Defaults to the
    /// task's first object.
    #[arg(long)]
    object: Option<Object>,
    /// robot or human.
    #[arg(long, default_value = "robot")]
    embodiment: Embodiment,
    /// Episode seed: it places the object and the end-effector.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Side of the learning-size images, in pixels.
    #[arg(long, default_value_t = 64)]
    image_size: usize,
    /// Side of the images for people, in pixels (at most 512).
    #[arg(long, default_value_t = 384)]
    large_size: usize,
    /// Output folder.
    #[arg(long, default_value = "out/scene")]
    out: PathBuf,
}

/// Everything `tactile.json` records about the scene's state.
#[derive(Debug, Serialize)]
struct SceneState<'a> {
    task: Task,
    object: Object,
    embodiment: Embodiment,
    seed: u64,
    tactile: &'a TactileReading,
    /// Summed force per finger `[left, right]`, newtons.
    tactile_sums: [f64; 2],
    proprio: Proprio,
    object_position: [f64; 3],
    object_yaw: f64,
}

pub fn run(args: SceneArgs) -> Result<()> {
    let object = args.object.unwrap_or(args.task.objects()[0]);
    let config = SimConfig { image_width: args.image_size, image_height: args.image_size, ..SimConfig::default() };
    let mut env = Env::new(config)?;
    let observation = env.reset(args.task, object, args.embodiment, args.seed)?;
    let large = env.render_views(args.large_size, args.large_size)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    for ((camera, small), large) in CameraName::ALL.iter().zip(&observation.images).zip(&large) {
        small.save_png(&args.out.join(format!("{}.png", camera.name())))?;
        large.save_png(&args.out.join(format!("{}_large.png", camera.name())))?;
    }
    sim::RgbImage::hstack(&large).save_png(&args.out.join("views.png"))?;
    let (object_position, object_yaw) = env.object_pose()?;
    let state = SceneState {
        task: args.task,
        object,
        embodiment: args.embodiment,
        seed: args.seed,
        tactile: &observation.tactile,
        tactile_sums: observation.tactile.sums(),
        proprio: observation.proprio,
        object_position,
        object_yaw,
    };
    let path = args.out.join("tactile.json");
    std::fs::write(&path, serde_json::to_string_pretty(&state)?)
        .with_context(|| format!("writing {}", path.display()))?;
    println!(
        "wrote {}: side_left, side_right, wrist ({}px and {}px), views.png and tactile.json",
        args.out.display(),
        args.image_size,
        args.large_size
    );
    Ok(())
}
