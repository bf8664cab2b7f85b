//! What a dataset holds: its spec, its frames, and the feature table of `info.json`.

use crate::{DatasetError, Result};
use scenarios::{DemoStyle, Object, Phase, SeedDomain, Task};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// The LeRobot dataset format version written.
pub const CODEBASE_VERSION: &str = "v3.0";

/// Everything that decides a dataset's content besides its episodes. Saved in `info.json`
/// (under `jif_bench`) and compared on resume.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetSpec {
    pub style: DemoStyle,
    pub task: Task,
    pub objects: Vec<Object>,
    pub episodes_per_object: usize,
    /// The user's base seed; episode seeds derive from it.
    pub seed: u64,
    /// Where the episodes' scenes are drawn from: `demo`, or `validation` for a held-out set
    /// (probes, choosing hyperparameters) that shares no scene with any demo dataset.
    #[serde(default = "demo_domain")]
    pub seed_domain: SeedDomain,
    pub fps: u32,
    pub image_width: usize,
    pub image_height: usize,
    /// Camera names, in the order frames store them.
    pub cameras: Vec<String>,
    pub tactile_rows: usize,
    pub tactile_cols: usize,
    /// Episodes per data file.
    pub episodes_per_file: usize,
    /// Share of episodes whose first grasp misses and is retried (0 in datasets made before it).
    #[serde(default)]
    pub retry_share: f64,
}

/// The seed domain of datasets written before the spec recorded it.
fn demo_domain() -> SeedDomain {
    SeedDomain::Demo
}

impl DatasetSpec {
    /// Taxels on both pads together.
    pub fn tactile_len(&self) -> usize {
        2 * self.tactile_rows * self.tactile_cols
    }

    pub fn has_actions(&self) -> bool {
        self.style == DemoStyle::Teleop
    }

    /// The natural-language task of an object, as LeRobot's `task` strings.
    pub fn task_text(&self, object: Object) -> String {
        match self.task {
            Task::Grasp => format!("grasp the {object}"),
            Task::Peg => "insert the peg into the hole".to_owned(),
        }
    }

    /// The dataset's task strings, indexed by `task_index`: one per object for grasping, one for
    /// peg-in-hole.
    pub fn tasks(&self) -> Vec<String> {
        match self.task {
            Task::Grasp => self.objects.iter().map(|o| self.task_text(*o)).collect(),
            Task::Peg => vec![self.task_text(Object::Peg)],
        }
    }

    /// The `task_index` of an episode of `object`.
    pub fn task_index(&self, object: Object) -> usize {
        match self.task {
            Task::Grasp => self.objects.iter().position(|o| *o == object).unwrap_or(0),
            Task::Peg => 0,
        }
    }

    pub fn camera_key(camera: &str) -> String {
        format!("observation.images.{camera}")
    }

    /// The `features` table of `info.json`.
    pub fn features(&self) -> Value {
        let mut features = serde_json::Map::new();
        for camera in &self.cameras {
            features.insert(
                Self::camera_key(camera),
                json!({"dtype": "image", "shape": [self.image_height, self.image_width, 3], "names": ["height", "width", "channel"]}),
            );
        }
        let float = |n: usize, names: Value| json!({"dtype": "float32", "shape": [n], "names": names});
        features.insert("observation.tactile".into(), float(self.tactile_len(), json!({"layout": ["pad", "row", "col"], "pads": ["left", "right"], "rows": self.tactile_rows, "cols": self.tactile_cols})));
        features.insert("observation.tactile_sums".into(), float(2, json!(["left", "right"])));
        features.insert("observation.state".into(), float(5, json!(["x", "y", "z", "yaw", "opening"])));
        features.insert(
            "observation.environment_state".into(),
            float(ENVIRONMENT_STATE_LEN, json!(ENVIRONMENT_STATE_NAMES)),
        );
        if self.has_actions() {
            features.insert("action".into(), float(5, json!(scenarios::Action::COMPONENTS)));
        }
        let scalar = |dtype: &str| json!({"dtype": dtype, "shape": [1], "names": null});
        features.insert(
            "phase_index".into(),
            json!({"dtype": "int64", "shape": [1], "names": Phase::ALL.iter().map(|p| p.name()).collect::<Vec<_>>()}),
        );
        features.insert("timestamp".into(), scalar("float32"));
        features.insert("frame_index".into(), scalar("int64"));
        features.insert("episode_index".into(), scalar("int64"));
        features.insert("index".into(), scalar("int64"));
        features.insert("task_index".into(), scalar("int64"));
        Value::Object(features)
    }

    pub(crate) fn check_frame(&self, frame: &Frame) -> Result<()> {
        let bad = |m: String| Err(DatasetError::Frame(m));
        if frame.images.len() != self.cameras.len() {
            return bad(format!("{} images for {} cameras", frame.images.len(), self.cameras.len()));
        }
        for image in &frame.images {
            if (image.width, image.height) != (self.image_width, self.image_height)
                || image.pixels.len() != image.width * image.height * 3
            {
                return bad(format!(
                    "image of {}x{} ({} bytes), expected {}x{}",
                    image.width,
                    image.height,
                    image.pixels.len(),
                    self.image_width,
                    self.image_height
                ));
            }
        }
        if frame.tactile.len() != self.tactile_len() {
            return bad(format!("{} taxels, expected {}", frame.tactile.len(), self.tactile_len()));
        }
        if frame.action.is_some() != self.has_actions() {
            return bad(format!(
                "a {} dataset {} actions",
                self.style,
                if self.has_actions() { "needs" } else { "stores no" }
            ));
        }
        let values = frame
            .tactile
            .iter()
            .chain(&frame.tactile_sums)
            .chain(&frame.state)
            .chain(&frame.environment_state)
            .chain(frame.action.iter().flatten());
        if values.clone().any(|v| !v.is_finite()) {
            return bad("a non-finite value".into());
        }
        Ok(())
    }
}

/// One episode's entry in `meta/episodes`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeInfo {
    pub index: usize,
    pub object: Object,
    pub seed: u64,
    /// Index of the attempt (successful or not) that produced it, per object.
    pub attempt: u64,
    pub length: usize,
    /// Global index of its first frame.
    pub from: usize,
    pub file_index: usize,
    pub task_index: usize,
    /// Grasps that missed and were tried again in it.
    #[serde(default)]
    pub retries: u32,
}

/// A raw RGB image, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

/// Values of `observation.environment_state`: the object's body frame (metres, yaw in radians)
/// and the peg hole's centre on the table (zero in grasp scenes).
pub const ENVIRONMENT_STATE_NAMES: [&str; ENVIRONMENT_STATE_LEN] =
    ["object_x", "object_y", "object_z", "object_yaw", "hole_x", "hole_y"];
pub const ENVIRONMENT_STATE_LEN: usize = 6;

/// One frame, as written and as read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// One image per camera, in the spec's camera order.
    pub images: Vec<Image>,
    /// Both pads' taxels, left then right, row-major.
    pub tactile: Vec<f32>,
    pub tactile_sums: [f32; 2],
    /// `[x, y, z, yaw, opening]`.
    pub state: [f32; 5],
    /// The privileged scene state (LeRobot's `observation.environment_state`), in the order of
    /// [`ENVIRONMENT_STATE_NAMES`]. For oracle policies and analysis; the methods never read it.
    pub environment_state: [f32; ENVIRONMENT_STATE_LEN],
    /// `[dx, dy, dz, dyaw, gripper]`, teleop only.
    pub action: Option<[f32; 5]>,
    pub phase: Phase,
}

/// One finished episode to write.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub object: Object,
    pub seed: u64,
    pub frames: Vec<Frame>,
    /// Grasps that missed and were tried again.
    pub retries: u32,
}
