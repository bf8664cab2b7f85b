//! Scripted, randomised demonstrators. Human style drives the hand along minimum-jerk paths with
//! human-like variability (speed, approach angle, grasp point, hesitations) and keeps no actions;
//! teleop style drives the robot gripper towards waypoints the way an operator does (jitter,
//! overshoot and correction, pauses) and records the commanded deltas as actions. Both plan their
//! grasps from the object's geometry ([`crate::grasp`]). Peg-in-hole insertion searches around the
//! hole guided by touch when the peg lands on the fixture instead of in the hole.
//!
//! One file a part: `human.rs` and `teleop.rs` the two styles of movement, `pick.rs` the grasp
//! task (with its deliberate misses), `peg.rs` peg-in-hole; this file the episode and the steps
//! they share.

mod human;
mod peg;
mod pick;
mod teleop;

use crate::grasp::GraspPlan;
use crate::{Env, Observation, SimError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scenarios::{Action, DemoStyle, Object, Outcome, Phase, Task};
use std::f64::consts::{FRAC_PI_2, PI};

/// One recorded step: the observation, the action taken from it (teleop only) and its phase.
#[derive(Debug, Clone)]
pub struct DemoFrame {
    pub observation: Observation,
    /// [`Env::environment_state`] when the observation was made.
    pub environment_state: [f64; 6],
    pub action: Option<Action>,
    pub phase: Phase,
}

/// A finished demonstration.
#[derive(Debug, Clone)]
pub struct DemoEpisode {
    pub task: Task,
    pub object: Object,
    pub style: DemoStyle,
    pub seed: u64,
    pub frames: Vec<DemoFrame>,
    pub outcome: Outcome,
    /// Grasps that missed and were tried again.
    pub retries: u32,
}

/// What a demonstrator does beyond its style.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DemoOptions {
    /// Share of episodes, in [0, 1], whose first grasp misses (the fingers close a little high and
    /// off centre), after which the demonstrator re-opens, backs off, re-aligns and grasps again,
    /// as operators correct themselves. Policies learn from these what to do after a miss.
    pub retry_share: f64,
}

impl DemoOptions {
    pub fn validate(&self) -> Result<(), SimError> {
        if !(0.0..=1.0).contains(&self.retry_share) {
            return Err(SimError::Config(format!("retry share {} must be in [0, 1]", self.retry_share)));
        }
        Ok(())
    }
}

/// Widest opening between the pads, in metres, with a margin: 90 mm for the gripper, 85 mm for
/// the hand.
const MAX_OPENING: f64 = 0.085;
/// Lowest TCP height, in metres: the fingertips reach 18 mm below the TCP.
const MIN_GRASP_Z: f64 = 0.019;
/// Height the object is lifted to, in metres.
const LIFT_Z: f64 = 0.24;

/// A Cartesian target of the end-effector: `[x, y, z, yaw]` and the gripper closure.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pose {
    xyz_yaw: [f64; 4],
    gripper: f64,
}

/// Runs one demonstration episode with the environment's current config and no retries. The
/// episode seed places the scene and drives every random choice of the demonstrator.
pub fn record_demo(
    env: &mut Env,
    task: Task,
    object: Object,
    style: DemoStyle,
    seed: u64,
) -> Result<DemoEpisode, SimError> {
    record_demo_with(env, task, object, style, seed, DemoOptions::default())
}

/// [`record_demo`] with options (a share of episodes that miss their first grasp and retry).
pub fn record_demo_with(
    env: &mut Env,
    task: Task,
    object: Object,
    style: DemoStyle,
    seed: u64,
    options: DemoOptions,
) -> Result<DemoEpisode, SimError> {
    options.validate()?;
    let observation = env.reset(task, object, style.embodiment(), seed)?;
    // A stream apart from the scene's: the same seed places the scene identically in every style.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_DE30);
    // Drawn only when asked for, so that demos without retries keep their random stream.
    let retry = options.retry_share > 0.0 && rng.random_bool(options.retry_share);
    let mut demo = Demonstrator {
        env,
        style,
        rng,
        frames: Vec::new(),
        observation,
        outcome: Outcome::Running,
        gripper: 0.0,
        retry,
        retries: 0,
    };
    match task {
        Task::Grasp => demo.grasp()?,
        Task::Peg => demo.peg_in_hole()?,
    }
    // Hold still until the task's success predicate is settled or the episode ends.
    let hold = demo.pose();
    while demo.outcome == Outcome::Running {
        demo.step_towards(hold, if task == Task::Grasp { Phase::PostGrasp } else { Phase::Insertion })?;
    }
    Ok(DemoEpisode { task, object, style, seed, frames: demo.frames, outcome: demo.outcome, retries: demo.retries })
}

struct Demonstrator<'a> {
    env: &'a mut Env,
    style: DemoStyle,
    rng: ChaCha8Rng,
    frames: Vec<DemoFrame>,
    observation: Observation,
    outcome: Outcome,
    gripper: f64,
    /// Whether this episode's first grasp misses on purpose.
    retry: bool,
    retries: u32,
}

/// `angle` wrapped into (-PI, PI].
fn wrap(angle: f64) -> f64 {
    let a = (angle + PI).rem_euclid(2.0 * PI) - PI;
    if a <= -PI { a + 2.0 * PI } else { a }
}

/// Minimum-jerk progress at fraction `tau` of a movement.
fn min_jerk(tau: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

impl Demonstrator<'_> {
    fn pose(&self) -> Pose {
        let target = self.env.ee_target().unwrap_or([0.0; 4]);
        Pose { xyz_yaw: target, gripper: self.gripper }
    }

    fn normal(&mut self, std: f64) -> f64 {
        // Box-Muller: the demonstrator's noise, from its own stream.
        let u1: f64 = 1.0 - self.rng.random::<f64>();
        let u2: f64 = self.rng.random();
        std * (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }

    /// Executes one action, records the frame it was taken from, and returns whether the episode
    /// is over.
    fn act(&mut self, action: Action, phase: Phase) -> Result<bool, SimError> {
        if self.outcome != Outcome::Running {
            return Ok(true);
        }
        let action = self.env.config().action.clamp(action);
        self.gripper = action.gripper;
        let environment_state = self.env.environment_state()?;
        let (next, info) = self.env.step(&action)?;
        let recorded = (self.style == DemoStyle::Teleop).then_some(action);
        let observation = std::mem::replace(&mut self.observation, next);
        self.frames.push(DemoFrame { observation, environment_state, action: recorded, phase });
        self.outcome = info.outcome;
        Ok(self.outcome != Outcome::Running)
    }

    /// One step of the controller towards `goal`: the delta that closes the gap, bounded.
    fn step_towards(&mut self, goal: Pose, phase: Phase) -> Result<bool, SimError> {
        let now = self.pose().xyz_yaw;
        let [dx, dy, dz] = [0, 1, 2].map(|i| goal.xyz_yaw[i] - now[i]);
        let dyaw = wrap(goal.xyz_yaw[3] - now[3]);
        self.act(Action { dx, dy, dz, dyaw, gripper: goal.gripper }, phase)
    }

    /// Moves to `goal` in the demonstrator's style. Returns whether the episode ended on the way.
    fn move_to(&mut self, goal: Pose, phase: Phase) -> Result<bool, SimError> {
        match self.style {
            DemoStyle::Human => self.human_move(goal, phase),
            DemoStyle::Teleop => self.teleop_move(goal, phase),
        }
    }

    /// Closes (or opens) the fingers in place over a few steps.
    fn set_gripper(&mut self, closure: f64, phase: Phase) -> Result<bool, SimError> {
        let mut goal = self.pose();
        goal.gripper = closure;
        if self.move_to(goal, phase)? {
            return Ok(true);
        }
        let settle = match self.style {
            DemoStyle::Human => self.rng.random_range(2..=4),
            DemoStyle::Teleop => self.rng.random_range(3..=5),
        };
        for _ in 0..settle {
            if self.step_towards(goal, phase)? {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// The grasp, in world coordinates: the TCP position and the yaw that closes the fingers
    /// across the object, the yaw chosen nearest the current one (the fingers are symmetric).
    fn world_grasp(&mut self, plan: &GraspPlan, jitter_along: f64) -> Result<Pose, SimError> {
        let (origin, yaw) = self.env.object_frame()?;
        let axis = plan.closing_angle - FRAC_PI_2;
        let [px, py] = [plan.point[0] + jitter_along * axis.cos(), plan.point[1] + jitter_along * axis.sin()];
        let (c, s) = (yaw.cos(), yaw.sin());
        let x = origin[0] + c * px - s * py;
        let y = origin[1] + s * px + c * py;
        let z = (origin[2] + plan.z).max(MIN_GRASP_Z);
        // The fingers close along the end-effector's y axis.
        let current = self.pose().xyz_yaw[3];
        let closing = yaw + plan.closing_angle - FRAC_PI_2;
        let ee_yaw = current + wrap(2.0 * (closing - current)) / 2.0;
        Ok(Pose { xyz_yaw: [x, y, z, ee_yaw], gripper: 0.0 })
    }

    fn plan(&mut self) -> Result<GraspPlan, SimError> {
        let geometry = self.env.object_geometry()?;
        let mut candidates = geometry.grasp_candidates(MAX_OPENING);
        candidates.sort_by(|a, b| a.1.total_cmp(&b.1));
        let plan = match self.style {
            // A person does not always take the very best spot: one of the few best.
            DemoStyle::Human => {
                let pick = self.rng.random_range(0..candidates.len().clamp(1, 3));
                candidates.get(pick).map(|c| c.0)
            }
            DemoStyle::Teleop => candidates.first().map(|c| c.0),
        };
        plan.ok_or_else(|| SimError::Config("no feasible grasp on this object".into()))
    }
}
