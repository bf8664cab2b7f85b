//! The teleoperator's movement: proportional steps with hand jitter, overshoot and correction,
//! and pauses.

use super::{Demonstrator, MIN_GRASP_Z, Pose, wrap};
use crate::SimError;
use rand::Rng;
use scenarios::Phase;

impl Demonstrator<'_> {
    /// An operator's approach: proportional steps with hand jitter, sometimes an overshoot that
    /// is then corrected, and the odd pause.
    pub(super) fn teleop_move(&mut self, goal: Pose, phase: Phase) -> Result<bool, SimError> {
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
}
