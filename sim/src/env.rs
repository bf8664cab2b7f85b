//! The environment: `reset(task, object, embodiment, seed)` and `step(action)` at 10 Hz.

use crate::render::{CameraRenderer, camera_ids};
use crate::scene::{MAX_IMAGE_SIZE, SceneKey, SimConfig, compose_scene, taxel_name};
use crate::{RgbImage, SimError};
use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scenarios::{
    Action, CONTROL_HZ, CameraName, Embodiment, FailureReason, Object, Outcome, SuccessCriterion, SuccessTracker,
    TactileLayout, Task, TaskMeasurement,
};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::f64::consts::PI;
use std::sync::Arc;

/// Where a reset places things, in metres and radians, drawn uniformly from the episode seed.
mod placement {
    /// Grasp objects: centre within this square around the workspace centre, any yaw.
    pub const GRASP_OBJECT_XY: f64 = 0.08;
    /// Peg: x within ±PEG_X, y within PEG_Y.
    pub const PEG_X: f64 = 0.07;
    pub const PEG_Y: (f64, f64) = (-0.1, -0.03);
    /// Fixture: x within ±FIXTURE_X, y within FIXTURE_Y.
    pub const FIXTURE_X: f64 = 0.06;
    pub const FIXTURE_Y: (f64, f64) = (0.07, 0.11);
    /// End-effector start: above the workspace centre at START_Z, jittered by START_JITTER.
    pub const START_Z: f64 = 0.22;
    pub const START_JITTER: f64 = 0.02;
    pub const START_YAW_JITTER: f64 = 0.15;
}

/// Joint names of the 4-DoF base, in the order of the action deltas.
const BASE_JOINTS: [&str; 4] = ["ee_x", "ee_y", "ee_z", "ee_yaw"];
const BASE_ACTUATORS: [&str; 4] = ["act_x", "act_y", "act_z", "act_yaw"];
const GRIP_ACTUATORS: [&str; 2] = ["grip_left", "grip_right"];
const PADS: [&str; 2] = ["left", "right"];

/// The taxel readings of both pads, in newtons. `left` is the robot's left finger or the human's
/// index finger, `right` the robot's right finger or the human's thumb. Each grid is row-major,
/// row 0 at the fingertip end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TactileReading {
    pub rows: usize,
    pub cols: usize,
    pub left: Vec<f64>,
    pub right: Vec<f64>,
}

impl TactileReading {
    /// One summed channel per finger, `[left, right]`: what the paper's SingleTact sensors give.
    pub fn sums(&self) -> [f64; 2] {
        [self.left.iter().sum(), self.right.iter().sum()]
    }
}

/// Proprioception: the end-effector pose and the gripper opening.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Proprio {
    /// Tool centre point position in the world frame, metres.
    pub position: [f64; 3],
    /// Rotation about world z, radians.
    pub yaw: f64,
    /// Distance between the two fingertip pads, metres.
    pub opening: f64,
}

impl Proprio {
    /// As a flat vector `[x, y, z, yaw, opening]`.
    pub fn to_array(&self) -> [f64; 5] {
        let [x, y, z] = self.position;
        [x, y, z, self.yaw, self.opening]
    }
}

/// What the agent sees after a reset or a step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// The three views in the order of [`CameraName::ALL`]; empty when rendering is off.
    pub images: Vec<RgbImage>,
    pub tactile: TactileReading,
    pub proprio: Proprio,
}

impl Observation {
    /// The image of one camera, when rendering is on.
    pub fn image(&self, camera: CameraName) -> Option<&RgbImage> {
        let index = CameraName::ALL.iter().position(|c| *c == camera)?;
        self.images.get(index)
    }
}

/// What happened in a step besides the observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInfo {
    pub outcome: Outcome,
    /// Control steps taken in this episode.
    pub step: usize,
    pub measurement: TaskMeasurement,
    /// Simulated seconds since the reset.
    pub time: f64,
}

/// Element ids and array addresses of a loaded scene, looked up once.
#[derive(Debug)]
struct SceneIds {
    base_qpos: [usize; 4],
    base_ctrl: [usize; 4],
    grip_ctrl: [usize; 2],
    object_qpos: usize,
    object_body: usize,
    pad_bodies: [usize; 2],
    /// Sensor data addresses of the taxels: left pad then right pad, row-major.
    taxels: Vec<usize>,
    cameras: [usize; 3],
    object_spawn_z: f64,
    fixture: Option<Fixture>,
}

#[derive(Debug, Clone, Copy)]
struct Fixture {
    mocap: usize,
    hole_half_width: f64,
    top_z: f64,
}

struct Lookup<'a> {
    model: &'a MjModel,
    scene: String,
}

impl Lookup<'_> {
    fn id(&self, kind: MjtObjBase, label: &'static str, name: &str) -> Result<usize, SimError> {
        self.model.name_to_id(kind, name).ok_or_else(|| SimError::MissingElement {
            scene: self.scene.clone(),
            kind: label,
            name: name.to_owned(),
        })
    }

    fn qpos(&self, joint: &str) -> Result<usize, SimError> {
        let id = self.id(MjtObjBase::mjOBJ_JOINT, "joint", joint)?;
        Ok(self.model.jnt_qposadr()[id] as usize)
    }

    fn numeric(&self, name: &str) -> Result<f64, SimError> {
        let id = self.id(MjtObjBase::mjOBJ_NUMERIC, "custom numeric", name)?;
        Ok(self.model.numeric_data()[self.model.numeric_adr()[id] as usize])
    }
}

impl SceneIds {
    fn look_up(model: &MjModel, key: SceneKey, layout: &TactileLayout) -> Result<Self, SimError> {
        let l = Lookup { model, scene: key.to_string() };
        let actuator = |name| l.id(MjtObjBase::mjOBJ_ACTUATOR, "actuator", name);
        let body = |name| l.id(MjtObjBase::mjOBJ_BODY, "body", name);
        let mut taxels = Vec::with_capacity(2 * layout.taxels_per_pad());
        for pad in PADS {
            for row in 0..layout.rows {
                for col in 0..layout.cols {
                    let id = l.id(MjtObjBase::mjOBJ_SENSOR, "sensor", &taxel_name(pad, row, col))?;
                    taxels.push(model.sensor_adr()[id] as usize);
                }
            }
        }
        let fixture = if key.task == Task::Peg {
            let fixture_body = body("fixture")?;
            let mocap = usize::try_from(model.body_mocapid()[fixture_body]).map_err(|_| SimError::Mjcf {
                scene: key.to_string(),
                message: "body `fixture` must be a mocap body".into(),
            })?;
            Some(Fixture { mocap, hole_half_width: l.numeric("hole_half_width")?, top_z: l.numeric("fixture_top_z")? })
        } else {
            None
        };
        Ok(Self {
            base_qpos: [
                l.qpos(BASE_JOINTS[0])?,
                l.qpos(BASE_JOINTS[1])?,
                l.qpos(BASE_JOINTS[2])?,
                l.qpos(BASE_JOINTS[3])?,
            ],
            base_ctrl: [
                actuator(BASE_ACTUATORS[0])?,
                actuator(BASE_ACTUATORS[1])?,
                actuator(BASE_ACTUATORS[2])?,
                actuator(BASE_ACTUATORS[3])?,
            ],
            grip_ctrl: [actuator(GRIP_ACTUATORS[0])?, actuator(GRIP_ACTUATORS[1])?],
            object_qpos: l.qpos("object_free")?,
            object_body: body("object")?,
            pad_bodies: [body("pad_left")?, body("pad_right")?],
            taxels,
            cameras: camera_ids(model, &l.scene)?,
            object_spawn_z: l.numeric("object_spawn_z")?,
            fixture,
        })
    }
}

/// A loaded scene mid-episode.
struct Episode {
    key: SceneKey,
    seed: u64,
    data: MjData<Arc<MjModel>>,
    ids: Arc<SceneIds>,
    /// Base target `[x, y, z, yaw]` that the position actuators track.
    target: [f64; 4],
    tracker: SuccessTracker,
    /// Height of the object's centre of mass once it settled after the reset.
    rest_com_z: f64,
    start_time: f64,
}

/// The simulator. One `Env` renders on the thread that made it; make one per thread.
pub struct Env {
    config: SimConfig,
    /// Compiled scenes, kept so that a reset into a known scene does not parse MJCF again.
    models: HashMap<SceneKey, (Arc<MjModel>, Arc<SceneIds>)>,
    episode: Option<Episode>,
    renderers: Vec<CameraRenderer>,
}

impl std::fmt::Debug for Env {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Env")
            .field("scene", &self.episode.as_ref().map(|e| e.key.to_string()))
            .field("config", &self.config)
            .finish()
    }
}

impl Env {
    /// An environment with a validated configuration. Scenes load on `reset`.
    pub fn new(config: SimConfig) -> Result<Self, SimError> {
        config.validate()?;
        Ok(Self { config, models: HashMap::new(), episode: None, renderers: Vec::new() })
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    fn current(&self) -> Result<&Episode, SimError> {
        self.episode.as_ref().ok_or(SimError::NotReset)
    }

    fn current_mut(&mut self) -> Result<&mut Episode, SimError> {
        self.episode.as_mut().ok_or(SimError::NotReset)
    }

    /// Physics substeps per control step.
    pub fn substeps(&self) -> Result<usize, SimError> {
        let episode = self.current()?;
        Ok(substeps_of(episode.data.model()))
    }

    /// The MuJoCo model of the current scene.
    pub fn model(&self) -> Result<&MjModel, SimError> {
        Ok(self.current()?.data.model())
    }

    /// The MuJoCo data of the current episode, read-only.
    pub fn data(&self) -> Result<&MjData<Arc<MjModel>>, SimError> {
        Ok(&self.current()?.data)
    }

    fn scene(&mut self, key: SceneKey) -> Result<(Arc<MjModel>, Arc<SceneIds>), SimError> {
        if let Some((model, ids)) = self.models.get(&key) {
            return Ok((model.clone(), ids.clone()));
        }
        let model = compose_scene(&self.config, key)?.load(self.config.timestep)?;
        let ids = Arc::new(SceneIds::look_up(&model, key, &self.config.tactile)?);
        let model = Arc::new(model);
        self.models.insert(key, (model.clone(), ids.clone()));
        Ok((model, ids))
    }

    /// Starts an episode: loads the scene, places the object (and fixture) and the end-effector
    /// from `seed`, lets the scene settle, and returns the first observation. The same seed gives
    /// bit-identical observations.
    pub fn reset(
        &mut self,
        task: Task,
        object: Object,
        embodiment: Embodiment,
        seed: u64,
    ) -> Result<Observation, SimError> {
        let key = SceneKey::new(task, object, embodiment)?;
        let (model, ids) = self.scene(key)?;
        let mut data = MjData::new(model);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);

        let (object_xy, fixture_xy) = match task {
            Task::Grasp => {
                let r = placement::GRASP_OBJECT_XY;
                ([rng.random_range(-r..r), rng.random_range(-r..r)], None)
            }
            Task::Peg => {
                let peg = [
                    rng.random_range(-placement::PEG_X..placement::PEG_X),
                    rng.random_range(placement::PEG_Y.0..placement::PEG_Y.1),
                ];
                let fixture = [
                    rng.random_range(-placement::FIXTURE_X..placement::FIXTURE_X),
                    rng.random_range(placement::FIXTURE_Y.0..placement::FIXTURE_Y.1),
                ];
                (peg, Some(fixture))
            }
        };
        let object_yaw = rng.random_range(-PI..PI);
        let j = placement::START_JITTER;
        let target = [
            rng.random_range(-j..j),
            rng.random_range(-j..j),
            placement::START_Z + rng.random_range(-j..j),
            rng.random_range(-placement::START_YAW_JITTER..placement::START_YAW_JITTER),
        ];

        let q = ids.object_qpos;
        data.qpos_mut()[q..q + 7]
            .copy_from_slice(&free_pose([object_xy[0], object_xy[1], ids.object_spawn_z], object_yaw));
        for (axis, &adr) in ids.base_qpos.iter().enumerate() {
            data.qpos_mut()[adr] = target[axis];
        }
        if let (Some(fixture), Some([fx, fy])) = (ids.fixture, fixture_xy) {
            data.mocap_pos_mut()[fixture.mocap] = [fx, fy, 0.0];
        }
        let mut episode = Episode {
            key,
            seed,
            data,
            ids,
            target,
            tracker: SuccessTracker::new(SuccessCriterion::for_task(task)),
            rest_com_z: 0.0,
            start_time: 0.0,
        };
        episode.write_controls(0.0);
        episode.data.forward();
        let settle_steps = (self.config.settle_time / episode.data.model().opt().timestep).round() as usize;
        for _ in 0..settle_steps {
            episode.data.step();
            if is_unstable(&episode.data) {
                return Err(SimError::Mjcf {
                    scene: key.to_string(),
                    message: format!("the scene is unstable while settling after the reset with seed {seed}"),
                });
            }
        }
        episode.rest_com_z = episode.data.xipos()[episode.ids.object_body][2];
        episode.start_time = episode.data.time();
        self.episode = Some(episode);
        self.observe()
    }

    /// Executes one action for one control period (0.1 s of physics) and returns the new
    /// observation and what happened. A NaN or infinite action is refused before anything moves;
    /// out-of-range components are clamped to the [`scenarios::ActionSpec`]. If the physics
    /// diverges, the episode ends with [`FailureReason::SimUnstable`]; it is never reset silently.
    pub fn step(&mut self, action: &Action) -> Result<(Observation, StepInfo), SimError> {
        action.check_finite()?;
        let action = self.config.action.clamp(*action);
        let episode = self.current_mut()?;
        if let Outcome::Failure(_) | Outcome::Success = episode.tracker.outcome() {
            return Err(SimError::EpisodeOver(format!("{:?}", episode.tracker.outcome())));
        }
        let deltas = [action.dx, action.dy, action.dz, action.dyaw];
        for (axis, delta) in deltas.into_iter().enumerate() {
            let [lo, hi] = episode.data.model().actuator_ctrlrange()[episode.ids.base_ctrl[axis]];
            episode.target[axis] = (episode.target[axis] + delta).clamp(lo, hi);
        }
        episode.write_controls(action.gripper);
        let substeps = substeps_of(episode.data.model());
        let mut unstable = false;
        for _ in 0..substeps {
            episode.data.step();
            if is_unstable(&episode.data) {
                unstable = true;
                break;
            }
        }
        let measurement = episode.measure();
        let outcome = if unstable {
            episode.tracker.fail(FailureReason::SimUnstable)
        } else {
            episode.tracker.update(&measurement)
        };
        let info = StepInfo {
            outcome,
            step: episode.tracker.steps(),
            measurement,
            time: episode.data.time() - episode.start_time,
        };
        Ok((self.observe()?, info))
    }

    /// Places the object at `position` (its body frame, metres) with `yaw` (radians), at rest.
    /// For scripted set-ups and for tests that need the object somewhere particular.
    pub fn set_object_pose(&mut self, position: [f64; 3], yaw: f64) -> Result<(), SimError> {
        let episode = self.current_mut()?;
        let q = episode.ids.object_qpos;
        episode.data.qpos_mut()[q..q + 7].copy_from_slice(&free_pose(position, yaw));
        let dof = episode.data.model().jnt_dofadr()
            [episode.data.model().body_jntadr()[episode.ids.object_body] as usize] as usize;
        episode.data.qvel_mut()[dof..dof + 6].fill(0.0);
        episode.data.forward();
        Ok(())
    }

    /// The object's centre of mass (metres) and yaw (radians) in the world frame.
    pub fn object_pose(&self) -> Result<([f64; 3], f64), SimError> {
        let episode = self.current()?;
        let (_, yaw) = self.object_frame()?;
        Ok((episode.data.xipos()[episode.ids.object_body], yaw))
    }

    /// The object's body frame: its origin (metres) and yaw (radians) in the world frame.
    pub fn object_frame(&self) -> Result<([f64; 3], f64), SimError> {
        let episode = self.current()?;
        let q = episode.ids.object_qpos;
        let qpos = &episode.data.qpos()[q..q + 7];
        Ok(([qpos[0], qpos[1], qpos[2]], quat_yaw([qpos[3], qpos[4], qpos[5], qpos[6]])))
    }

    /// The object's collision geometry in its body frame, for grasp planning.
    pub fn object_geometry(&self) -> Result<crate::grasp::ObjectGeometry, SimError> {
        let episode = self.current()?;
        crate::grasp::ObjectGeometry::from_model(
            episode.data.model(),
            episode.ids.object_body,
            &episode.key.to_string(),
        )
    }

    /// The peg-in-hole fixture: the hole's centre on the table (metres), its half width and the
    /// height of the fixture's top. None outside the peg task.
    pub fn fixture(&self) -> Result<Option<([f64; 3], f64, f64)>, SimError> {
        let episode = self.current()?;
        Ok(episode.ids.fixture.map(|f| (episode.data.mocap_pos()[f.mocap], f.hole_half_width, f.top_z)))
    }

    /// The privileged scene state `[object x, y, z, yaw, hole x, hole y]`: the object's body frame
    /// and the peg hole's centre (zero without a fixture). Metres and radians, world frame.
    pub fn environment_state(&self) -> Result<[f64; 6], SimError> {
        let ([x, y, z], yaw) = self.object_frame()?;
        let [hx, hy] = self.fixture()?.map_or([0.0, 0.0], |(centre, _, _)| [centre[0], centre[1]]);
        Ok([x, y, z, yaw, hx, hy])
    }

    /// The end-effector target `[x, y, z, yaw]` that the base servos track (metres, radians).
    pub fn ee_target(&self) -> Result<[f64; 4], SimError> {
        Ok(self.current()?.target)
    }

    /// The current episode's scene and seed.
    pub fn episode(&self) -> Option<(SceneKey, u64)> {
        self.episode.as_ref().map(|e| (e.key, e.seed))
    }

    /// The current observation (rendered at the learning size when rendering is on).
    pub fn observe(&mut self) -> Result<Observation, SimError> {
        let images = if self.config.render {
            self.render_views(self.config.image_width, self.config.image_height)?
        } else {
            Vec::new()
        };
        let episode = self.current()?;
        Ok(Observation { images, tactile: episode.tactile(&self.config.tactile), proprio: episode.proprio() })
    }

    /// Renders the three views at any size up to 512x512, for people or for other resolutions.
    pub fn render_views(&mut self, width: usize, height: usize) -> Result<Vec<RgbImage>, SimError> {
        if !(1..=MAX_IMAGE_SIZE).contains(&width) || !(1..=MAX_IMAGE_SIZE).contains(&height) {
            return Err(SimError::Config(format!(
                "image size {width}x{height} is outside 1..={MAX_IMAGE_SIZE} pixels"
            )));
        }
        // The field itself, not `current_mut`: the renderers are borrowed beside it.
        let episode = self.episode.as_mut().ok_or(SimError::NotReset)?;
        let index = match self.renderers.iter().position(|r| r.size() == (width, height)) {
            Some(index) => index,
            None => {
                self.renderers.push(CameraRenderer::new(episode.data.model(), width, height)?);
                self.renderers.len() - 1
            }
        };
        let renderer = &mut self.renderers[index];
        episode.ids.cameras.iter().map(|&id| renderer.render(&mut episode.data, id)).collect()
    }

    /// Renders one camera by name at the learning size.
    pub fn render_camera(&mut self, camera: &str) -> Result<RgbImage, SimError> {
        let camera: CameraName = camera.parse()?;
        let index = CameraName::ALL.iter().position(|c| *c == camera).unwrap_or_default();
        let mut views = self.render_views(self.config.image_width, self.config.image_height)?;
        Ok(views.swap_remove(index))
    }
}

impl Episode {
    fn write_controls(&mut self, gripper: f64) {
        let ids = self.ids.clone();
        let ranges: Vec<[f64; 2]> = ids.grip_ctrl.iter().map(|&a| self.data.model().actuator_ctrlrange()[a]).collect();
        let ctrl = self.data.ctrl_mut();
        for (axis, &actuator) in ids.base_ctrl.iter().enumerate() {
            ctrl[actuator] = self.target[axis];
        }
        for (&actuator, [open, closed]) in ids.grip_ctrl.iter().zip(ranges) {
            ctrl[actuator] = open + gripper * (closed - open);
        }
    }

    fn tactile(&self, layout: &TactileLayout) -> TactileReading {
        let sensordata = self.data.sensordata();
        let per_pad = layout.taxels_per_pad();
        let read = |adrs: &[usize]| adrs.iter().map(|&a| sensordata[a]).collect();
        TactileReading {
            rows: layout.rows,
            cols: layout.cols,
            left: read(&self.ids.taxels[..per_pad]),
            right: read(&self.ids.taxels[per_pad..]),
        }
    }

    fn proprio(&self) -> Proprio {
        let qpos = self.data.qpos();
        let [x, y, z, yaw] = self.ids.base_qpos.map(|adr| qpos[adr]);
        let [a, b] = self.ids.pad_bodies.map(|body| self.data.xpos()[body]);
        let opening = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        Proprio { position: [x, y, z], yaw, opening }
    }

    fn measure(&self) -> TaskMeasurement {
        let com = self.data.xipos()[self.ids.object_body];
        match self.ids.fixture {
            None => TaskMeasurement::Grasp { lift: com[2] - self.rest_com_z, height_above_table: com[2] },
            Some(fixture) => {
                let hole = self.data.mocap_pos()[fixture.mocap];
                // The spawn height of the peg's frame is its half height above the table.
                let bottom = com[2] - self.ids.object_spawn_z;
                TaskMeasurement::Peg {
                    depth: fixture.top_z - bottom,
                    lateral_offset: ((com[0] - hole[0]).powi(2) + (com[1] - hole[1]).powi(2)).sqrt(),
                    hole_half_width: fixture.hole_half_width,
                    height_above_table: com[2],
                }
            }
        }
    }
}

fn substeps_of(model: &MjModel) -> usize {
    ((1.0 / CONTROL_HZ) / model.opt().timestep).round().max(1.0) as usize
}

/// MuJoCo flags a diverging simulation in its warning counters (auto-reset is disabled in the
/// MJCF, so the bad state stays visible); a non-finite state is checked too.
fn is_unstable(data: &MjData<Arc<MjModel>>) -> bool {
    let warnings = data.warning();
    let flagged = [MjtWarning::mjWARN_BADQPOS, MjtWarning::mjWARN_BADQVEL, MjtWarning::mjWARN_BADQACC]
        .iter()
        .any(|&w| warnings[w as usize].number > 0);
    flagged || !data.qpos().iter().chain(data.qvel()).all(|v| v.is_finite())
}

/// Free-joint coordinates `[x, y, z, qw, qx, qy, qz]` of a body at `position`, turned by `yaw`
/// about z.
fn free_pose(position: [f64; 3], yaw: f64) -> [f64; 7] {
    let [x, y, z] = position;
    [x, y, z, (yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]
}

/// Rotation about z of a quaternion `[w, x, y, z]`.
fn quat_yaw([w, x, y, z]: [f64; 4]) -> f64 {
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}
