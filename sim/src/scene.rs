//! Composing a scene's MJCF from the fragments in `assets/` and loading it into MuJoCo.
//!
//! A scene is `common.xml` (table, lights, side cameras, options) + one embodiment
//! (`embodiments/robot.xml` or `embodiments/human.xml`) + one object (`objects/<name>.xml`). The
//! taxel grid of the fingertip pads is generated from the [`TactileLayout`] and included by the
//! embodiment files (`taxels_left.xml`, `taxels_right.xml`, `tactile_sensors.xml`), so that both
//! embodiments share one layout. Everything is served to MuJoCo from a virtual file system.

use crate::SimError;
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_auxiliary::MjVfs;
use scenarios::{ActionSpec, Embodiment, Object, TactileLayout, Task};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Which scene to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct SceneKey {
    pub task: Task,
    pub object: Object,
    pub embodiment: Embodiment,
}

impl SceneKey {
    /// A key whose object belongs to its task.
    pub fn new(task: Task, object: Object, embodiment: Embodiment) -> Result<Self, SimError> {
        task.check_object(object)?;
        Ok(Self { task, object, embodiment })
    }
}

impl std::fmt::Display for SceneKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}/{}", self.task, self.object, self.embodiment)
    }
}

/// How the simulator is set up. Units: pixels, seconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimConfig {
    /// Folder holding `common.xml`, `embodiments/` and `objects/`.
    pub assets_dir: PathBuf,
    /// Width of the learning camera images, in pixels (at most 512, the offscreen buffer).
    pub image_width: usize,
    /// Height of the learning camera images, in pixels (at most 512).
    pub image_height: usize,
    /// Whether `reset` and `step` render the cameras. Off for physics-only work.
    pub render: bool,
    pub tactile: TactileLayout,
    pub action: ActionSpec,
    /// Simulated seconds the scene settles after a reset before the first observation.
    pub settle_time: f64,
    /// Physics timestep override in seconds; `None` keeps the MJCF's 2 ms.
    pub timestep: Option<f64>,
}

/// The offscreen framebuffer size set in `common.xml`; larger renders are refused.
pub(crate) const MAX_IMAGE_SIZE: usize = 512;

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            assets_dir: Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets"),
            image_width: 64,
            image_height: 64,
            render: true,
            tactile: TactileLayout::default(),
            action: ActionSpec::default(),
            settle_time: 0.3,
            timestep: None,
        }
    }
}

impl SimConfig {
    /// Rejects values the simulator cannot honour, before any work starts.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |msg: String| Err(SimError::Config(msg));
        let size_ok = |s: usize| (1..=MAX_IMAGE_SIZE).contains(&s);
        if !size_ok(self.image_width) || !size_ok(self.image_height) {
            return bad(format!(
                "image size {}x{} is outside 1..={MAX_IMAGE_SIZE} pixels",
                self.image_width, self.image_height
            ));
        }
        if self.tactile.rows == 0 || self.tactile.cols == 0 {
            return bad(format!("tactile grid {}x{} has no taxels", self.tactile.rows, self.tactile.cols));
        }
        if !(self.tactile.pad_width > 0.0 && self.tactile.pad_height > 0.0) {
            return bad("tactile pad size must be positive".into());
        }
        if !(self.action.max_translation > 0.0 && self.action.max_rotation > 0.0) {
            return bad("action bounds must be positive".into());
        }
        if !(self.settle_time >= 0.0 && self.settle_time.is_finite()) {
            return bad(format!("settle_time {} must be a finite, non-negative number of seconds", self.settle_time));
        }
        if let Some(dt) = self.timestep
            && !(dt > 0.0 && dt <= 0.1)
        {
            return bad(format!("timestep {dt} s is outside (0, 0.1]"));
        }
        Ok(())
    }
}

/// The files of one composed scene: `scene.xml` and everything it includes, by VFS name.
#[derive(Debug, Clone)]
pub struct SceneFiles {
    pub key: SceneKey,
    pub files: Vec<(String, Vec<u8>)>,
}

impl SceneFiles {
    /// Writes the scene into `dir`, so that plain MuJoCo (`mujoco.MjModel.from_xml_path`) loads
    /// `dir/scene.xml` exactly as the simulator does.
    pub fn write_to(&self, dir: &Path) -> Result<PathBuf, SimError> {
        for (name, bytes) in &self.files {
            let path = dir.join(name);
            let write_err = |source| SimError::Write { path: path.clone(), source };
            if let Some(parent) = path.parent() {
                std::fs::create_dir_all(parent).map_err(write_err)?;
            }
            std::fs::write(&path, bytes).map_err(write_err)?;
        }
        Ok(dir.join("scene.xml"))
    }

    /// Compiles the scene with MuJoCo.
    pub fn load(&self, timestep: Option<f64>) -> Result<MjModel, SimError> {
        let mjcf_err = |message: String| SimError::Mjcf { scene: self.key.to_string(), message };
        let mut vfs = MjVfs::new();
        for (name, bytes) in &self.files {
            vfs.add_from_buffer(name, bytes).map_err(|e| mjcf_err(format!("{name}: {e}")))?;
        }
        let mut model = MjModel::from_xml_vfs("scene.xml", &vfs).map_err(|e| mjcf_err(model_error_text(e)))?;
        if let Some(dt) = timestep {
            model.opt_mut().timestep = dt;
        }
        Ok(model)
    }
}

fn model_error_text(error: MjModelError) -> String {
    match error {
        MjModelError::LoadFailed(message) => message,
        other => other.to_string(),
    }
}

/// Gathers the MJCF of a scene: the fragments from `assets_dir` and the generated taxel grid.
pub fn compose_scene(config: &SimConfig, key: SceneKey) -> Result<SceneFiles, SimError> {
    let fragments =
        ["common.xml".to_owned(), format!("embodiments/{}.xml", key.embodiment), format!("objects/{}.xml", key.object)];
    let mut root = format!("<mujoco model=\"jif_{}_{}_{}\">\n", key.task, key.object, key.embodiment);
    let mut files = Vec::with_capacity(fragments.len() + 4);
    for name in fragments {
        let path = config.assets_dir.join(&name);
        let bytes = std::fs::read(&path).map_err(|source| SimError::Asset { path, source })?;
        let _ = writeln!(root, "  <include file=\"{name}\"/>");
        files.push((name, bytes));
    }
    root.push_str("</mujoco>\n");
    files.push(("scene.xml".into(), root.into_bytes()));
    let tactile = config.tactile;
    files.push(("taxels_left.xml".into(), taxel_sites(&tactile, "left").into_bytes()));
    files.push(("taxels_right.xml".into(), taxel_sites(&tactile, "right").into_bytes()));
    files.push(("tactile_sensors.xml".into(), taxel_sensors(&tactile).into_bytes()));
    Ok(SceneFiles { key, files })
}

/// The name of the taxel in `row` and `col` of a pad; row 0 is at the fingertip end.
pub(crate) fn taxel_name(pad: &str, row: usize, col: usize) -> String {
    format!("taxel_{pad}_{row}_{col}")
}

/// Half thickness of a taxel cell across the pad surface, in metres: contact points lie within a
/// millimetre or two of the surface.
const TAXEL_HALF_DEPTH: f64 = 0.003;

/// How far the taxel grid reaches past the pad's edges, in metres. MuJoCo puts the contact points
/// of a flat face-on-face contact at the corners of the overlap, which for an object wider than the
/// pad are exactly the pad's edges: a grid flush with the edges would catch them only sometimes.
const TAXEL_EDGE_MARGIN: f64 = 0.002;

/// Taxel sites in the pad body's frame: the pad surface is its x-y plane, its outward normal +z.
/// The left pad's y axis points up the finger and the right pad's down, so row 0 is placed at the
/// fingertip end on both.
fn taxel_sites(layout: &TactileLayout, pad: &str) -> String {
    let (w, h) = (layout.pad_width + 2.0 * TAXEL_EDGE_MARGIN, layout.pad_height + 2.0 * TAXEL_EDGE_MARGIN);
    let (cell_w, cell_h) = (w / layout.cols as f64, h / layout.rows as f64);
    let up = if pad == "left" { 1.0 } else { -1.0 };
    let mut xml = String::from("<mujoco>\n");
    for row in 0..layout.rows {
        for col in 0..layout.cols {
            let x = -w / 2.0 + (col as f64 + 0.5) * cell_w;
            let y = up * (-h / 2.0 + (row as f64 + 0.5) * cell_h);
            let _ = writeln!(
                xml,
                "  <site name=\"{}\" type=\"box\" pos=\"{x:.5} {y:.5} 0\" size=\"{:.5} {:.5} {TAXEL_HALF_DEPTH}\" \
                 rgba=\"0.2 0.8 1 0\" group=\"4\"/>",
                taxel_name(pad, row, col),
                cell_w / 2.0,
                cell_h / 2.0,
            );
        }
    }
    xml.push_str("</mujoco>\n");
    xml
}

fn taxel_sensors(layout: &TactileLayout) -> String {
    let mut xml = String::from("<mujoco>\n  <sensor>\n");
    for pad in ["left", "right"] {
        for row in 0..layout.rows {
            for col in 0..layout.cols {
                let name = taxel_name(pad, row, col);
                let _ = writeln!(xml, "    <touch name=\"{name}\" site=\"{name}\"/>");
            }
        }
    }
    xml.push_str("  </sensor>\n</mujoco>\n");
    xml
}
