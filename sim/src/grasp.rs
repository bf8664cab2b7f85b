//! Grasp planning from an object's collision geometry, with parry3d shape queries: the object's
//! MuJoCo geoms become a parry compound in the object's frame; its bounding box gives the principal
//! (long) axis; rays across it give the width along the closing direction at each station along
//! that axis. The chosen grasp is the narrow part, nearest the centre of mass, that the fingers can
//! close on, the way a person takes a hammer by the handle near the head.

use crate::SimError;
use mujoco_rs::prelude::*;
use parry3d::math::{Isometry, Point, Real, Translation, Vector};
use parry3d::na::{Quaternion, UnitQuaternion};
use parry3d::query::Ray;
use parry3d::shape::SharedShape;

/// Spacing of the stations along the principal axis, metres.
const STATION: f64 = 0.005;
/// Half the width of a fingertip along the object's axis, with a margin, metres.
const FINGER_HALF_WIDTH: f64 = 0.018;

/// An object's collision shape in its body frame (metres), with its centre of mass.
#[derive(Clone)]
pub struct ObjectGeometry {
    shape: SharedShape,
    com: [f64; 3],
}

impl std::fmt::Debug for ObjectGeometry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ObjectGeometry(com {:?})", self.com)
    }
}

/// Where and how to close the fingers, in the object's body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspPlan {
    /// Grasp point (x, y) in the object frame, metres.
    pub point: [f64; 2],
    /// Height of the grasp point above the object frame's origin (middle of the cross-section).
    pub z: f64,
    /// Angle of the closing direction in the object frame, radians.
    pub closing_angle: f64,
    /// Object width along the closing direction at the grasp point, metres.
    pub width: f64,
    /// Half the object's extent along the principal axis, metres.
    pub half_length: f64,
}

fn geom_shape(kind: MjtGeomBase, size: [f64; 3]) -> Option<(SharedShape, UnitQuaternion<Real>)> {
    let [a, b, c] = size.map(|s| s as Real);
    // parry's capsules and cylinders run along y; MuJoCo's along z.
    let y_to_z = UnitQuaternion::from_axis_angle(&Vector::x_axis(), std::f32::consts::FRAC_PI_2);
    let identity = UnitQuaternion::identity();
    match kind {
        MjtGeomBase::mjGEOM_SPHERE => Some((SharedShape::ball(a), identity)),
        MjtGeomBase::mjGEOM_BOX => Some((SharedShape::cuboid(a, b, c), identity)),
        MjtGeomBase::mjGEOM_CAPSULE => Some((SharedShape::capsule_y(b, a), y_to_z)),
        MjtGeomBase::mjGEOM_CYLINDER => Some((SharedShape::cylinder(b, a), y_to_z)),
        MjtGeomBase::mjGEOM_ELLIPSOID => {
            // No ellipsoid in parry: the convex hull of points on its surface.
            let mut points = Vec::new();
            for i in 0..=8 {
                let theta = std::f32::consts::PI * i as f32 / 8.0;
                for j in 0..16 {
                    let phi = 2.0 * std::f32::consts::PI * j as f32 / 16.0;
                    points.push(Point::new(a * theta.sin() * phi.cos(), b * theta.sin() * phi.sin(), c * theta.cos()));
                }
            }
            SharedShape::convex_hull(&points).map(|s| (s, identity))
        }
        _ => None,
    }
}

impl ObjectGeometry {
    /// The collidable geoms of `body` in `model`.
    pub fn from_model(model: &MjModel, body: usize, scene: &str) -> Result<Self, SimError> {
        let mut parts = Vec::new();
        for geom in 0..model.ffi().ngeom as usize {
            if model.geom_bodyid()[geom] as usize != body || model.geom_contype()[geom] == 0 {
                continue;
            }
            let Some((shape, axis)) = geom_shape(model.geom_type()[geom], model.geom_size()[geom]) else { continue };
            let [x, y, z] = model.geom_pos()[geom].map(|v| v as Real);
            let [qw, qx, qy, qz] = model.geom_quat()[geom].map(|v| v as Real);
            let rotation = UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz)) * axis;
            parts.push((Isometry::from_parts(Translation::new(x, y, z), rotation), shape));
        }
        if parts.is_empty() {
            return Err(SimError::MissingElement {
                scene: scene.to_owned(),
                kind: "collidable geom on body",
                name: "object".into(),
            });
        }
        let com = model.body_ipos()[body];
        Ok(Self { shape: SharedShape::compound(parts), com })
    }

    /// Axis-aligned bounds in the object frame: (min, max).
    pub fn bounds(&self) -> ([f64; 3], [f64; 3]) {
        let aabb = self.shape.compute_local_aabb();
        let to = |p: Point<Real>| [p.x, p.y, p.z].map(f64::from);
        (to(aabb.mins), to(aabb.maxs))
    }

    /// Extent of the object along the horizontal direction `angle` through (x, y) at height z:
    /// the distance between the entry points of two opposite rays, or None if the line misses.
    pub fn width_at(&self, x: f64, y: f64, z: f64, angle: f64) -> Option<f64> {
        let reach: Real = 1.0;
        let dir = Vector::new(angle.cos() as Real, angle.sin() as Real, 0.0);
        let centre = Point::new(x as Real, y as Real, z as Real);
        let hit = |d: Vector<Real>| {
            let ray = Ray::new(centre - d * reach, d);
            self.shape.cast_local_ray(&ray, 2.0 * reach, false).map(|t| f64::from(reach - t))
        };
        Some(hit(dir)? + hit(-dir)?)
    }

    /// Top and bottom of the object above (x, y): the vertical extent of its cross-section.
    pub fn vertical_extent_at(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let (lo, hi) = self.bounds();
        let down = Ray::new(Point::new(x as Real, y as Real, (hi[2] + 0.1) as Real), Vector::new(0.0, 0.0, -1.0));
        let up = Ray::new(Point::new(x as Real, y as Real, (lo[2] - 0.1) as Real), Vector::new(0.0, 0.0, 1.0));
        let top = hi[2] + 0.1 - f64::from(self.shape.cast_local_ray(&down, 1.0, false)?);
        let bottom = lo[2] - 0.1 + f64::from(self.shape.cast_local_ray(&up, 1.0, false)?);
        Some((top, bottom))
    }

    /// Every feasible grasp along the principal axis, 5 mm apart, with its score (lower is
    /// better): distance from the centre of mass plus half the width under the fingers.
    pub fn grasp_candidates(&self, max_opening: f64) -> Vec<(GraspPlan, f64)> {
        let (lo, hi) = self.bounds();
        let along_x = hi[0] - lo[0] >= hi[1] - lo[1];
        let (axis_angle, half_length) =
            if along_x { (0.0, (hi[0] - lo[0]) / 2.0) } else { (std::f64::consts::FRAC_PI_2, (hi[1] - lo[1]) / 2.0) };
        let closing_angle = axis_angle + std::f64::consts::FRAC_PI_2;
        let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        let (ux, uy) = (axis_angle.cos(), axis_angle.sin());
        let com_along = (self.com[0] - centre[0]) * ux + (self.com[1] - centre[1]) * uy;
        // Width and height at every station, 5 mm apart.
        let steps = (2.0 * half_length / STATION) as i64;
        let stations: Vec<(f64, Option<(f64, f64)>)> = (0..=steps)
            .map(|k| {
                let s = -half_length + STATION * k as f64;
                let (x, y) = (centre[0] + s * ux, centre[1] + s * uy);
                let section = self.vertical_extent_at(x, y).and_then(|(top, bottom)| {
                    let z = (top + bottom) / 2.0;
                    Some((z, self.width_at(x, y, z, closing_angle)?))
                });
                (s, section)
            })
            .collect();
        let reach = (FINGER_HALF_WIDTH / STATION).ceil() as usize;
        let mut candidates = Vec::new();
        for (i, &(s, section)) in stations.iter().enumerate() {
            let Some((z, _)) = section else { continue };
            // The fingers cover a band along the axis: the widest part of the object under them
            // decides whether they fit.
            let band = &stations[i.saturating_sub(reach)..(i + reach + 1).min(stations.len())];
            let width = band.iter().filter_map(|(_, sec)| sec.map(|(_, w)| w)).fold(0.0, f64::max);
            // Room for the fingers on both sides, and not a sliver that slips out.
            if width < 0.008 || width > max_opening - 0.02 {
                continue;
            }
            let plan =
                GraspPlan { point: [centre[0] + s * ux, centre[1] + s * uy], z, closing_angle, width, half_length };
            candidates.push((plan, (s - com_along).abs() + 0.5 * width));
        }
        candidates
    }

    /// The best grasp for fingers that open to `max_opening` metres.
    pub fn plan_grasp(&self, max_opening: f64) -> Option<GraspPlan> {
        self.grasp_candidates(max_opening).into_iter().min_by(|a, b| a.1.total_cmp(&b.1)).map(|(plan, _)| plan)
    }
}
