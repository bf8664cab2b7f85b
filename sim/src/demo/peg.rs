//! Peg-in-hole: take the peg near its top, carry it over the hole, and search around the first
//! guess guided by touch.

use super::{Demonstrator, Pose};
use crate::SimError;
use rand::Rng;
use scenarios::{DemoStyle, Phase};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

impl Demonstrator<'_> {
    pub(super) fn peg_in_hole(&mut self) -> Result<(), SimError> {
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
