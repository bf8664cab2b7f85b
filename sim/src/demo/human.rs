//! The human demonstrator's movement: minimum-jerk paths at a speed drawn per movement.

use super::{Demonstrator, Pose, min_jerk, wrap};
use crate::SimError;
use rand::Rng;
use scenarios::Phase;

impl Demonstrator<'_> {
    /// A minimum-jerk movement over a duration drawn from the hand's speed for this distance.
    pub(super) fn human_move(&mut self, goal: Pose, phase: Phase) -> Result<bool, SimError> {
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
}
