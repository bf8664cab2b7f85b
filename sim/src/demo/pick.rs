//! The grasp task: reach above the object, descend, close, lift; and a first grasp that misses
//! on purpose before it.

use super::{Demonstrator, LIFT_Z, Pose};
use crate::SimError;
use rand::Rng;
use scenarios::{DemoStyle, Phase};
use std::f64::consts::PI;

impl Demonstrator<'_> {
    /// Reach above the object, descend, close, lift. The grasp is `z_offset` metres above the
    /// middle of the object's cross-section.
    pub(super) fn pick(&mut self, phases: [Phase; 3], jitter_along: f64, z_offset: f64) -> Result<bool, SimError> {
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
        // People sometimes hesitate before closing. An operator always settles on the grasp pose
        // and holds it for a step or more before closing, so that a policy closing a little
        // early closes on the grasp and not above it.
        let pause = match self.style {
            DemoStyle::Human if self.rng.random_bool(0.4) => self.rng.random_range(1..=3),
            DemoStyle::Human => 0,
            DemoStyle::Teleop => self.rng.random_range(2..=4),
        };
        for _ in 0..pause {
            if self.step_towards(grasp, phases[0])? {
                return Ok(true);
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

    pub(super) fn grasp(&mut self) -> Result<(), SimError> {
        let jitter = if self.style == DemoStyle::Human { self.rng.random_range(-0.006..0.006) } else { 0.0 };
        self.pick([Phase::PreGrasp, Phase::Grasp, Phase::PostGrasp], jitter, 0.0)?;
        Ok(())
    }
}
