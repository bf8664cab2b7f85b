//! Offscreen rendering of the three cameras, headless on the CPU through EGL (Mesa llvmpipe).

use crate::{RgbImage, SimError};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use scenarios::CameraName;
use std::sync::Arc;

/// One offscreen renderer at a fixed image size. It renders any of the model's fixed cameras.
pub(crate) struct CameraRenderer {
    renderer: MjRenderer,
    width: usize,
    height: usize,
}

impl std::fmt::Debug for CameraRenderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "CameraRenderer({}x{})", self.width, self.height)
    }
}

fn render_err(e: impl std::fmt::Display) -> SimError {
    SimError::Render(e.to_string())
}

impl CameraRenderer {
    pub(crate) fn new(model: &MjModel, width: usize, height: usize) -> Result<Self, SimError> {
        let renderer = MjRenderer::builder()
            .width(width as u32)
            .height(height as u32)
            .build(model)
            .map_err(|e| SimError::Render(format!("could not create a {width}x{height} EGL renderer: {e:?}")))?;
        Ok(Self { renderer, width, height })
    }

    pub(crate) fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Renders the fixed camera `camera_id` of `data`'s current state.
    pub(crate) fn render(&mut self, data: &mut MjData<Arc<MjModel>>, camera_id: usize) -> Result<RgbImage, SimError> {
        self.renderer.set_camera(MjvCamera::new_fixed(camera_id));
        self.renderer.sync_data(data).map_err(render_err)?;
        self.renderer.render().map_err(render_err)?;
        let pixels = self.renderer.rgb_flat().ok_or_else(|| render_err("RGB rendering is disabled"))?.to_vec();
        Ok(RgbImage { width: self.width, height: self.height, pixels })
    }
}

/// Camera ids of the three views, looked up once per model.
pub(crate) fn camera_ids(model: &MjModel, scene: &str) -> Result<[usize; 3], SimError> {
    let mut ids = [0; 3];
    for (id, camera) in ids.iter_mut().zip(CameraName::ALL) {
        *id = model.name_to_id(MjtObjBase::mjOBJ_CAMERA, camera.name()).ok_or_else(|| SimError::MissingElement {
            scene: scene.to_owned(),
            kind: "camera",
            name: camera.name().to_owned(),
        })?;
    }
    Ok(ids)
}
