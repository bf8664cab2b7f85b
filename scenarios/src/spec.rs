//! What an observation holds and what an action means.

use serde::{Deserialize, Serialize};

/// Control rate of every task, in Hz: one action per 0.1 s of simulated time.
pub const CONTROL_HZ: f64 = 10.0;

named_enum!(
    /// The three RGB views. Both embodiments carry the same three: two fixed side views and one on
    /// the wrist. Observations store them in the order of `ALL`.
    CameraName, "camera", {
        SideLeft => "side_left",
        SideRight => "side_right",
        Wrist => "wrist",
    }
);

/// The taxel grid on each fingertip pad. Both embodiments use the same layout; each taxel is a
/// MuJoCo `touch` sensor (the summed normal contact force inside its cell, in newtons).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TactileLayout {
    /// Cells along the pad's height (the finger's length).
    pub rows: usize,
    /// Cells across the pad's width.
    pub cols: usize,
    /// Pad width in metres.
    pub pad_width: f64,
    /// Pad height in metres.
    pub pad_height: f64,
}

impl Default for TactileLayout {
    fn default() -> Self {
        Self { rows: 4, cols: 4, pad_width: 0.024, pad_height: 0.032 }
    }
}

impl TactileLayout {
    /// Taxels on one pad.
    pub fn taxels_per_pad(&self) -> usize {
        self.rows * self.cols
    }
}

/// Bounds of the action space. An action moves the end-effector target by a bounded delta in one
/// control step and sets the gripper closure.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActionSpec {
    /// Largest |dx|, |dy|, |dz| per control step, in metres.
    pub max_translation: f64,
    /// Largest |dyaw| per control step, in radians.
    pub max_rotation: f64,
}

impl Default for ActionSpec {
    fn default() -> Self {
        Self { max_translation: 0.025, max_rotation: 0.25 }
    }
}

impl ActionSpec {
    /// Number of action components: dx, dy, dz, dyaw, gripper.
    pub const DIM: usize = 5;

    /// The action's components clamped into the bounds: deltas to the per-step limits, the
    /// gripper to [0, 1]. Policies emit slightly out-of-range values; clamping is the contract.
    pub fn clamp(&self, action: Action) -> Action {
        let t = self.max_translation;
        let r = self.max_rotation;
        Action {
            dx: action.dx.clamp(-t, t),
            dy: action.dy.clamp(-t, t),
            dz: action.dz.clamp(-t, t),
            dyaw: action.dyaw.clamp(-r, r),
            gripper: action.gripper.clamp(0.0, 1.0),
        }
    }
}

/// One control command: an end-effector delta in the world frame and a gripper closure.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Action {
    /// Target translation along world x, in metres.
    pub dx: f64,
    /// Target translation along world y, in metres.
    pub dy: f64,
    /// Target translation along world z, in metres.
    pub dz: f64,
    /// Target rotation about world z, in radians.
    pub dyaw: f64,
    /// Gripper closure: 0 fully open, 1 fully closed (squeezing whatever is between the pads).
    pub gripper: f64,
}

named_enum!(
    /// What a policy's action vector means. The environment takes deltas; a policy may instead
    /// predict where the end-effector target should be (position control, which Diffusion Policy
    /// found to learn far better than velocity control), and the controller turns that back into a
    /// delta from its current target.
    ActionTargets, "action targets", {
        /// `[dx, dy, dz, dyaw, gripper]` as the environment takes them.
        Delta => "delta",
        /// `[x, y, z, yaw, gripper]`: the end-effector target after the action (metres, radians).
        Absolute => "absolute",
    }
);

impl ActionTargets {
    /// An episode's recorded actions as policy targets. `start` is the end-effector target
    /// `[x, y, z, yaw]` before the first action (after a reset, the pose the hand settled at).
    pub fn encode(self, start: [f64; 4], actions: &[[f64; ActionSpec::DIM]]) -> Vec<[f64; ActionSpec::DIM]> {
        match self {
            Self::Delta => actions.to_vec(),
            Self::Absolute => {
                let mut target = start;
                actions
                    .iter()
                    .map(|action| {
                        for (t, d) in target.iter_mut().zip(action) {
                            *t += d;
                        }
                        [target[0], target[1], target[2], target[3], action[4]]
                    })
                    .collect()
            }
        }
    }

    /// The environment's action for a policy output, given the controller's current target.
    pub fn decode(self, output: [f64; ActionSpec::DIM], target: [f64; 4]) -> [f64; ActionSpec::DIM] {
        match self {
            Self::Delta => output,
            Self::Absolute => {
                let mut action = output;
                for (a, t) in action.iter_mut().zip(target) {
                    *a -= t;
                }
                action
            }
        }
    }
}

/// An action that cannot be executed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActionError {
    #[error("an action has {expected} components (dx, dy, dz, dyaw, gripper), got {got}")]
    WrongLength { expected: usize, got: usize },
    #[error("action component {index} ({component}) is not finite: {value}")]
    NotFinite { index: usize, component: &'static str, value: f64 },
}

impl Action {
    /// Component names, in the order of [`Action::to_array`].
    pub const COMPONENTS: [&'static str; ActionSpec::DIM] = ["dx", "dy", "dz", "dyaw", "gripper"];

    /// Builds an action from a flat slice, rejecting a wrong length and NaN or infinite values.
    pub fn from_slice(values: &[f64]) -> Result<Self, ActionError> {
        let [dx, dy, dz, dyaw, gripper]: [f64; ActionSpec::DIM] =
            values.try_into().map_err(|_| ActionError::WrongLength { expected: ActionSpec::DIM, got: values.len() })?;
        let action = Action { dx, dy, dz, dyaw, gripper };
        action.check_finite()?;
        Ok(action)
    }

    /// Rejects NaN and infinite components.
    pub fn check_finite(&self) -> Result<(), ActionError> {
        match self.to_array().iter().enumerate().find(|(_, v)| !v.is_finite()) {
            Some((index, &value)) => Err(ActionError::NotFinite { index, component: Self::COMPONENTS[index], value }),
            None => Ok(()),
        }
    }

    /// The components as `[dx, dy, dz, dyaw, gripper]`.
    pub fn to_array(&self) -> [f64; ActionSpec::DIM] {
        [self.dx, self.dy, self.dz, self.dyaw, self.gripper]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn action_from_slice_checks_length_and_finiteness() {
        let ok = Action::from_slice(&[0.01, 0.0, -0.02, 0.1, 1.0]).expect("valid action");
        assert_eq!(ok.to_array(), [0.01, 0.0, -0.02, 0.1, 1.0]);
        assert_eq!(Action::from_slice(&[0.0; 4]), Err(ActionError::WrongLength { expected: 5, got: 4 }));
        let err = Action::from_slice(&[0.0, 0.0, f64::NAN, 0.0, 0.0]).expect_err("NaN");
        assert!(matches!(err, ActionError::NotFinite { index: 2, component: "dz", .. }));
        assert!(Action::from_slice(&[0.0, 0.0, 0.0, f64::INFINITY, 0.0]).is_err());
    }

    #[test]
    fn absolute_targets_integrate_the_deltas_and_decode_back() {
        let actions = [[0.01, 0.0, -0.02, 0.1, 0.0], [0.01, 0.02, 0.0, -0.1, 1.0]];
        let start = [0.1, -0.1, 0.2, 0.5];
        let targets = ActionTargets::Absolute.encode(start, &actions);
        let expected = [[0.11, -0.1, 0.18, 0.6, 0.0], [0.12, -0.08, 0.18, 0.5, 1.0]];
        for (got, want) in targets.iter().zip(expected) {
            assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-12), "{got:?} vs {want:?}");
        }
        let decoded = ActionTargets::Absolute.decode(targets[1], [0.11, -0.1, 0.18, 0.6]);
        assert!(decoded.iter().zip(actions[1]).all(|(g, w)| (g - w).abs() < 1e-12), "{decoded:?}");
        assert_eq!(ActionTargets::Delta.encode(start, &actions), actions.to_vec());
        assert_eq!(ActionTargets::Delta.decode(actions[0], start), actions[0]);
    }

    #[test]
    fn clamp_bounds_each_component() {
        let spec = ActionSpec::default();
        let wild = Action { dx: 1.0, dy: -1.0, dz: 0.001, dyaw: -3.0, gripper: 1.7 };
        let clamped = spec.clamp(wild);
        assert_eq!(clamped.to_array(), [0.025, -0.025, 0.001, -0.25, 1.0]);
    }

    #[test]
    fn default_tactile_layout_is_four_by_four() {
        let layout = TactileLayout::default();
        assert_eq!(layout.taxels_per_pad(), 16);
        let names: Vec<_> = CameraName::ALL.iter().map(|c| c.name()).collect();
        assert_eq!(names, ["side_left", "side_right", "wrist"]);
        assert!("top".parse::<CameraName>().is_err());
    }
}
