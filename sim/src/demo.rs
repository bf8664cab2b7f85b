//! Scripted, randomised demonstrators. Human style drives the hand along minimum-jerk paths with
//! human-like variability (speed, approach angle, grasp point, hesitations) and keeps no actions;
//! teleop style drives the robot gripper towards waypoints the way an operator does (jitter,
//! overshoot and correction, pauses) and records the commanded deltas as actions. Both plan their
//! grasps from the object's geometry ([`crate::grasp`]). Peg-in-hole insertion searches around the
//! hole guided by touch when the peg lands on the fixture instead of in the hole.

use crate::grasp::GraspPlan;
use crate::{Env, Observation, SimError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scenarios::{Action, DemoStyle, Object, Outcome, Phase, Task};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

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

    /// A minimum-jerk movement over a duration drawn from the hand's speed for this distance.
    fn human_move(&mut self, goal: Pose, phase: Phase) -> Result<bool, SimError> {
        let start = self.pose();
        let distance = (0..3).map(|i| (goal.xyz_yaw[i] - start.xyz_yaw[i]).powi(2)).sum::<f64>().sqrt();
        let turn = wrap(goal.xyz_yaw[3] - start.xyz_yaw[3]).abs();
        let speed = self.rng.random_range(0.12..0.22); // m/s
        let seconds = (distance / speed).max(turn / 1.2).max(0.4) * self.rng.random_range(0.9..1.2);
        let steps = (seconds * scenarios::CONTROL_HZ).ceil() as usize;
        let yaw_gap = wrap(goal.xyz_yaw[3] - start.xyz_yaw[3]);
        for k in 1..=steps {
            let s = min_jerk(k as f64 / steps as f64);
            let mut via = goal;
            for i in 0..3 {
                via.xyz_yaw[i] = start.xyz_yaw[i] + s * (goal.xyz_yaw[i] - start.xyz_yaw[i]);
            }
            via.xyz_yaw[3] = start.xyz_yaw[3] + s * yaw_gap;
            via.gripper = start.gripper + s * (goal.gripper - start.gripper);
            if self.step_towards(via, phase)? {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// An operator's approach: proportional steps with hand jitter, sometimes an overshoot that
    /// is then corrected, and the odd pause.
    fn teleop_move(&mut self, goal: Pose, phase: Phase) -> Result<bool, SimError> {
        let start = self.pose();
        let travel: Vec<f64> = (0..3).map(|i| goal.xyz_yaw[i] - start.xyz_yaw[i]).collect();
        let distance = travel.iter().map(|d| d * d).sum::<f64>().sqrt();
        let mut goals = vec![goal];
        if distance > 0.03 && self.rng.random_bool(0.35) {
            let over = self.rng.random_range(0.005..0.015) / distance;
            let mut past = goal;
            for (p, t) in past.xyz_yaw.iter_mut().zip(&travel) {
                *p += t * over;
            }
            past.xyz_yaw[2] = past.xyz_yaw[2].max(MIN_GRASP_Z);
            goals.insert(0, past);
        }
        let gain = self.rng.random_range(0.45..0.75);
        for target in goals {
            for _ in 0..40 {
                let now = self.pose().xyz_yaw;
                let gap = (0..3).map(|i| (target.xyz_yaw[i] - now[i]).powi(2)).sum::<f64>().sqrt();
                if gap < 0.004 && wrap(target.xyz_yaw[3] - now[3]).abs() < 0.03 {
                    break;
                }
                if self.rng.random_bool(0.04) {
                    for _ in 0..self.rng.random_range(1..=3) {
                        if self.step_towards(Pose { xyz_yaw: now, ..target }, phase)? {
                            return Ok(true);
                        }
                    }
                    continue;
                }
                let mut via = target;
                for (v, n) in via.xyz_yaw.iter_mut().zip(now).take(3) {
                    *v = n + gain * (*v - n) + self.normal(0.0015);
                }
                via.xyz_yaw[3] = now[3] + gain * wrap(target.xyz_yaw[3] - now[3]) + self.normal(0.01);
                if self.step_towards(via, phase)? {
                    return Ok(true);
                }
            }
        }
        Ok(false)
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

    /// Reach above the object, descend, close, lift. The grasp is `z_offset` metres above the
    /// middle of the object's cross-section.
    fn pick(&mut self, phases: [Phase; 3], jitter_along: f64, z_offset: f64) -> Result<bool, SimError> {
        let plan = self.plan()?;
        let mut grasp = self.world_grasp(&plan, jitter_along)?;
        grasp.xyz_yaw[2] += z_offset;
        let mut above = grasp;
        above.xyz_yaw[2] = grasp.xyz_yaw[2] + self.rng.random_range(0.06..0.1);
        if self.style == DemoStyle::Human {
            // People come in at an angle: the approach starts off to one side.
            let angle = self.rng.random_range(-PI..PI);
            let offset = self.rng.random_range(0.015..0.035);
            above.xyz_yaw[0] += offset * angle.cos();
            above.xyz_yaw[1] += offset * angle.sin();
        }
        if self.move_to(above, phases[0])? {
            return Ok(true);
        }
        if self.retry {
            if self.missed_grasp(grasp, phases)? {
                return Ok(true);
            }
            // Re-aligned on the object where it now lies.
            grasp = self.world_grasp(&plan, jitter_along)?;
            grasp.xyz_yaw[2] += z_offset;
        }
        if self.move_to(grasp, phases[0])? {
            return Ok(true);
        }
        if self.style == DemoStyle::Human && self.rng.random_bool(0.4) {
            for _ in 0..self.rng.random_range(1..=3) {
                if self.step_towards(grasp, phases[0])? {
                    return Ok(true); // a hesitation before closing
                }
            }
        }
        if self.set_gripper(1.0, phases[1])? {
            return Ok(true);
        }
        let mut lifted = self.pose();
        lifted.xyz_yaw[2] = LIFT_Z + self.rng.random_range(-0.01..0.02);
        self.move_to(lifted, phases[2])
    }

    /// A first grasp that misses: the fingers close 3-5 cm above `grasp` and up to 8 mm off
    /// centre, on air or on the object's top, then open again and back off upwards. Returns
    /// whether the episode ended on the way.
    fn missed_grasp(&mut self, grasp: Pose, phases: [Phase; 3]) -> Result<bool, SimError> {
        let mut miss = grasp;
        let (angle, off) = (self.rng.random_range(-PI..PI), self.rng.random_range(0.0..0.008));
        miss.xyz_yaw[0] += off * angle.cos();
        miss.xyz_yaw[1] += off * angle.sin();
        miss.xyz_yaw[2] += self.rng.random_range(0.03..0.05);
        if self.move_to(miss, phases[0])? || self.set_gripper(1.0, phases[1])? || self.set_gripper(0.0, phases[0])? {
            return Ok(true);
        }
        let mut back = self.pose();
        back.xyz_yaw[2] += self.rng.random_range(0.01..0.03);
        self.retries += 1;
        self.move_to(back, phases[0])
    }

    fn grasp(&mut self) -> Result<(), SimError> {
        let jitter = if self.style == DemoStyle::Human { self.rng.random_range(-0.006..0.006) } else { 0.0 };
        self.pick([Phase::PreGrasp, Phase::Grasp, Phase::PostGrasp], jitter, 0.0)?;
        Ok(())
    }

    fn peg_in_hole(&mut self) -> Result<(), SimError> {
        // The peg is taken near its top, so that the fingertips stay above the fixture while the
        // peg goes in, and with some uncertainty about where it sits between the fingers.
        let jitter = self.rng.random_range(-0.003..0.003);
        let above_centre = match self.style {
            DemoStyle::Human => HAND_PEG_GRASP_ABOVE_CENTRE,
            DemoStyle::Teleop => GRIPPER_PEG_GRASP_ABOVE_CENTRE,
        };
        if self.pick([Phase::Reach, Phase::Reach, Phase::Transport], jitter, above_centre)? {
            return Ok(());
        }
        let Some((hole, _, top_z)) = self.env.fixture()? else {
            return Err(SimError::Config("peg-in-hole without a fixture".into()));
        };
        // Vision places the hole only to within a few millimetres: about the clearance.
        let error = [self.normal(0.0025).clamp(-0.005, 0.005), self.normal(0.0025).clamp(-0.005, 0.005)];
        let (peg, _) = self.env.object_pose()?;
        let tcp = self.observation.proprio.position;
        // Where the peg hangs from the TCP, as seen once it was lifted.
        let hold = [peg[0] - tcp[0], peg[1] - tcp[1], tcp[2] - peg[2]];
        // Turn the peg square to the hole: its faces sit at a multiple of 90 degrees to the fixture.
        let (_, peg_yaw) = self.env.object_pose()?;
        let misalignment = (peg_yaw + FRAC_PI_4).rem_euclid(FRAC_PI_2) - FRAC_PI_4;
        let mut above = self.pose();
        above.xyz_yaw[3] -= misalignment;
        above.xyz_yaw[0] = hole[0] + error[0] - hold[0];
        above.xyz_yaw[1] = hole[1] + error[1] - hold[1];
        above.xyz_yaw[2] = top_z + APPROACH_CLEARANCE + PEG_HALF + hold[2];
        if self.move_to(above, Phase::Transport)? {
            return Ok(());
        }
        self.insert(above)
    }

    /// Lowers the peg; when touch says it landed on the fixture instead of going into the hole
    /// (the load on the pads shifts as the peg is pushed against the grip), or the hand feels it
    /// stop, lifts back and tries the next point of a tight spiral around the first guess.
    fn insert(&mut self, above: Pose) -> Result<(), SimError> {
        let mut probes = vec![[0.0, 0.0]];
        // A hexagonal grid 2 mm apart (less than the 2.5 mm clearance) out to 6 mm, nearest first.
        for i in -4i32..=4 {
            for j in -4i32..=4 {
                let p = [PROBE_SPACING * (f64::from(i) + 0.5 * f64::from(j)), PROBE_SPACING * 0.866 * f64::from(j)];
                if (p[0] != 0.0 || p[1] != 0.0) && p[0].hypot(p[1]) <= 0.006 {
                    probes.push(p);
                }
            }
        }
        probes.sort_by(|a, b| a[0].hypot(a[1]).total_cmp(&b[0].hypot(b[1])));
        // A lighter grip, so that a peg that meets the fixture shifts between the pads and the
        // touch sensors feel it.
        if self.set_gripper(INSERTION_GRIP, Phase::Insertion)? {
            return Ok(());
        }
        let depth_steps = ((INSERTION_TARGET + HOVER) / INSERTION_STEP).ceil() as usize;
        for offset in probes {
            let mut start = above;
            start.xyz_yaw[0] += offset[0];
            start.xyz_yaw[1] += offset[1];
            start.xyz_yaw[2] -= APPROACH_CLEARANCE - HOVER;
            start.gripper = INSERTION_GRIP;
            // A short hop to the next probe: straight there, without the reach's flourishes.
            for _ in 0..2 {
                if self.step_towards(start, Phase::Insertion)? {
                    return Ok(());
                }
            }
            let reference = self.observation.tactile.clone();
            let mut goal = start;
            let mut blocked = false;
            for _ in 0..depth_steps {
                goal.xyz_yaw[2] -= INSERTION_STEP;
                if self.step_towards(goal, Phase::Insertion)? {
                    return Ok(());
                }
                let lag = self.observation.proprio.position[2] - goal.xyz_yaw[2];
                if tactile_shift(&reference, &self.observation.tactile) > 0.3 || lag > 0.003 {
                    blocked = true;
                    break;
                }
            }
            let entered = start.xyz_yaw[2] - self.observation.proprio.position[2] > HOVER + 0.003;
            if blocked && entered {
                // Partly in and jammed: wiggle and keep pressing, as a person would.
                for k in 0..WIGGLE_STEPS {
                    let mut jiggle = goal;
                    let phase_angle = k as f64 * 2.1;
                    jiggle.xyz_yaw[0] += 0.0008 * phase_angle.cos();
                    jiggle.xyz_yaw[1] += 0.0008 * phase_angle.sin();
                    jiggle.xyz_yaw[2] = goal.xyz_yaw[2] - INSERTION_STEP * k as f64 / 2.0;
                    if self.step_towards(jiggle, Phase::Insertion)? {
                        return Ok(());
                    }
                }
                return Ok(());
            }
            if !blocked {
                return Ok(()); // in: hold it there while the success predicate settles
            }
        }
        Ok(())
    }
}

/// Control steps of wiggling a jammed, partly inserted peg.
const WIGGLE_STEPS: usize = 8;

/// Spacing of the search probes around the first guess, metres.
const PROBE_SPACING: f64 = 0.002;
/// Height of the peg's bottom above the fixture's top when it arrives over the hole, metres.
const APPROACH_CLEARANCE: f64 = 0.005;
/// Height of the peg's bottom above the fixture's top while hopping between probes, metres.
const HOVER: f64 = 0.002;
/// Gripper closure while inserting: a little lighter than the carrying grip, so that a peg
/// pushed against the fixture rocks between the pads and the load on them shifts.
const INSERTION_GRIP: f64 = 0.9;
/// Half the peg's side, metres.
const PEG_HALF: f64 = 0.015;
/// How far above the peg's centre the fingers take it, metres: high enough that the fingertips
/// stay above the fixture while the peg goes in, low enough to hold it. The hand's tilted
/// fingertip caps reach less far below its TCP than the gripper's pads.
const GRIPPER_PEG_GRASP_ABOVE_CENTRE: f64 = 0.016;
const HAND_PEG_GRASP_ABOVE_CENTRE: f64 = 0.013;
/// Depth below the fixture's top the insertion aims for, metres (the criterion asks for 10 mm;
/// aiming deeper makes up for the peg riding up in the grip).
const INSERTION_TARGET: f64 = 0.016;
/// Descent per control step during insertion, metres.
const INSERTION_STEP: f64 = 0.002;

/// How far the pattern of load on the pads moved between two readings: the L1 distance between
/// the normalised row profiles of both pads (0 = same pattern, 2 = disjoint), plus the relative
/// change of the total load.
fn tactile_shift(reference: &crate::TactileReading, now: &crate::TactileReading) -> f64 {
    let profile = |r: &crate::TactileReading| -> Vec<f64> {
        let rows = r.rows;
        let mut p: Vec<f64> = (0..rows)
            .map(|row| (0..r.cols).map(|c| r.left[row * r.cols + c] + r.right[row * r.cols + c]).sum())
            .collect();
        let total: f64 = p.iter().sum::<f64>().max(1e-9);
        p.iter_mut().for_each(|v| *v /= total);
        p
    };
    let (a, b) = (profile(reference), profile(now));
    let pattern: f64 = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum();
    let load = |r: &crate::TactileReading| r.sums().iter().sum::<f64>();
    let change = (load(now) - load(reference)).abs() / load(reference).max(1e-6);
    pattern + change
}
