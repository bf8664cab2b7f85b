//! When an episode succeeds or fails. The simulator measures; the criteria here decide.

use crate::{CONTROL_HZ, Task};
use serde::{Deserialize, Serialize};

/// Grasp: the object is lifted at least `lift_height` above where it rested and held there for
/// `hold_duration`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraspCriterion {
    /// Metres above the object's resting height (its centre of mass).
    pub lift_height: f64,
    /// Seconds the lift must be held without interruption.
    pub hold_duration: f64,
}

impl Default for GraspCriterion {
    fn default() -> Self {
        Self { lift_height: 0.10, hold_duration: 1.0 }
    }
}

/// Peg-in-hole: the peg's bottom is at least `insertion_depth` below the fixture's top, with its
/// centre inside the hole, for `hold_duration`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PegCriterion {
    /// Metres below the fixture's top face.
    pub insertion_depth: f64,
    /// Seconds the insertion must hold.
    pub hold_duration: f64,
}

impl Default for PegCriterion {
    fn default() -> Self {
        Self { insertion_depth: 0.01, hold_duration: 0.2 }
    }
}

/// A task's success predicate and episode length.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "task")]
pub enum SuccessCriterion {
    Grasp { criterion: GraspCriterion, max_steps: usize },
    Peg { criterion: PegCriterion, max_steps: usize },
}

impl SuccessCriterion {
    /// The default criterion of a task: 12 s for a grasp, 25 s for a peg insertion.
    pub fn for_task(task: Task) -> Self {
        match task {
            Task::Grasp => Self::Grasp { criterion: GraspCriterion::default(), max_steps: 120 },
            Task::Peg => Self::Peg { criterion: PegCriterion::default(), max_steps: 250 },
        }
    }

    /// Control steps before an episode times out.
    pub fn max_steps(&self) -> usize {
        match *self {
            Self::Grasp { max_steps, .. } | Self::Peg { max_steps, .. } => max_steps,
        }
    }
}

/// What the simulator measured after a control step, in the task's terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "task")]
pub enum TaskMeasurement {
    Grasp {
        /// Height of the object's centre of mass above its resting height, in metres.
        lift: f64,
        /// Height of the object's centre of mass above the table top, in metres.
        height_above_table: f64,
    },
    Peg {
        /// Depth of the peg's bottom below the fixture's top face, in metres (negative above it).
        depth: f64,
        /// Horizontal distance of the peg's centre from the hole's axis, in metres.
        lateral_offset: f64,
        /// Half the hole's width, in metres.
        hole_half_width: f64,
        /// Height of the peg's centre above the table top, in metres.
        height_above_table: f64,
    },
}

impl TaskMeasurement {
    fn height_above_table(&self) -> f64 {
        match *self {
            Self::Grasp { height_above_table, .. } | Self::Peg { height_above_table, .. } => height_above_table,
        }
    }
}

/// Why an episode ended without success. Written as snake_case into result files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureReason {
    /// The episode ran out of steps.
    Timeout,
    /// The object left the table.
    Dropped,
    /// The physics diverged (MuJoCo raised a warning or the state holds NaN).
    SimUnstable,
}

impl FailureReason {
    /// The name used in result files.
    pub fn name(self) -> &'static str {
        match self {
            Self::Timeout => "timeout",
            Self::Dropped => "dropped",
            Self::SimUnstable => "sim_unstable",
        }
    }
}

/// Where an episode stands after a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    Running,
    Success,
    Failure(FailureReason),
}

impl Outcome {
    /// Whether the episode is over.
    pub fn is_done(self) -> bool {
        self != Outcome::Running
    }
}

/// Height below the table top at which an object counts as dropped off the table, in metres.
const DROPPED_BELOW_TABLE: f64 = -0.03;

/// Follows one episode step by step and decides its outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct SuccessTracker {
    criterion: SuccessCriterion,
    steps: usize,
    /// Seconds the success condition has held without interruption.
    held_for: f64,
    outcome: Outcome,
}

impl SuccessTracker {
    pub fn new(criterion: SuccessCriterion) -> Self {
        Self { criterion, steps: 0, held_for: 0.0, outcome: Outcome::Running }
    }

    /// Takes the measurement after one control step and returns the outcome so far. Once the
    /// episode is over, the outcome no longer changes.
    pub fn update(&mut self, measurement: &TaskMeasurement) -> Outcome {
        if self.outcome.is_done() {
            return self.outcome;
        }
        self.steps += 1;
        let dt = 1.0 / CONTROL_HZ;
        let (condition, hold_duration) = match (self.criterion, *measurement) {
            (SuccessCriterion::Grasp { criterion, .. }, TaskMeasurement::Grasp { lift, .. }) => {
                (lift >= criterion.lift_height, criterion.hold_duration)
            }
            (
                SuccessCriterion::Peg { criterion, .. },
                TaskMeasurement::Peg { depth, lateral_offset, hole_half_width, .. },
            ) => (depth >= criterion.insertion_depth && lateral_offset <= hole_half_width, criterion.hold_duration),
            // A measurement of the other task never satisfies the criterion.
            _ => (false, f64::INFINITY),
        };
        self.held_for = if condition { self.held_for + dt } else { 0.0 };
        // Compare in whole steps so that 1.0 s at 10 Hz is exactly 10 steps, free of rounding.
        let steps_needed = (hold_duration * CONTROL_HZ).round().max(1.0);
        self.outcome = if condition && (self.held_for * CONTROL_HZ).round() >= steps_needed {
            Outcome::Success
        } else if measurement.height_above_table() < DROPPED_BELOW_TABLE {
            Outcome::Failure(FailureReason::Dropped)
        } else if self.steps >= self.criterion.max_steps() {
            Outcome::Failure(FailureReason::Timeout)
        } else {
            Outcome::Running
        };
        self.outcome
    }

    /// Ends the episode as failed for a reason found outside the task (an unstable simulation).
    pub fn fail(&mut self, reason: FailureReason) -> Outcome {
        if !self.outcome.is_done() {
            self.outcome = Outcome::Failure(reason);
        }
        self.outcome
    }

    pub fn outcome(&self) -> Outcome {
        self.outcome
    }

    /// Control steps taken so far.
    pub fn steps(&self) -> usize {
        self.steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grasp(lift: f64) -> TaskMeasurement {
        TaskMeasurement::Grasp { lift, height_above_table: 0.03 + lift }
    }

    #[test]
    fn grasp_succeeds_after_one_second_of_lift() {
        let mut tracker = SuccessTracker::new(SuccessCriterion::for_task(Task::Grasp));
        for _ in 0..9 {
            assert_eq!(tracker.update(&grasp(0.12)), Outcome::Running);
        }
        assert_eq!(tracker.update(&grasp(0.12)), Outcome::Success, "10 steps at 10 Hz is 1 s");
        assert_eq!(tracker.update(&grasp(0.0)), Outcome::Success, "success is final");
    }

    #[test]
    fn interrupted_lift_restarts_the_hold() {
        let mut tracker = SuccessTracker::new(SuccessCriterion::for_task(Task::Grasp));
        for _ in 0..9 {
            tracker.update(&grasp(0.11));
        }
        tracker.update(&grasp(0.099));
        for _ in 0..9 {
            assert_eq!(tracker.update(&grasp(0.2)), Outcome::Running);
        }
        assert_eq!(tracker.update(&grasp(0.2)), Outcome::Success);
        assert_eq!(tracker.steps(), 20);
    }

    #[test]
    fn low_lift_times_out_and_falling_off_is_dropped() {
        let criterion = SuccessCriterion::Grasp { criterion: GraspCriterion::default(), max_steps: 5 };
        let mut tracker = SuccessTracker::new(criterion);
        for _ in 0..4 {
            assert_eq!(tracker.update(&grasp(0.05)), Outcome::Running);
        }
        assert_eq!(tracker.update(&grasp(0.05)), Outcome::Failure(FailureReason::Timeout));

        let mut tracker = SuccessTracker::new(criterion);
        let fell = TaskMeasurement::Grasp { lift: -0.3, height_above_table: -0.27 };
        assert_eq!(tracker.update(&fell), Outcome::Failure(FailureReason::Dropped));
    }

    #[test]
    fn peg_needs_depth_and_to_be_inside_the_hole() {
        let peg = |depth, lateral_offset| TaskMeasurement::Peg {
            depth,
            lateral_offset,
            hole_half_width: 0.0175,
            height_above_table: 0.03,
        };
        let mut tracker = SuccessTracker::new(SuccessCriterion::for_task(Task::Peg));
        assert_eq!(tracker.update(&peg(0.03, 0.03)), Outcome::Running, "beside the hole");
        assert_eq!(tracker.update(&peg(0.009, 0.0)), Outcome::Running, "not deep enough");
        assert_eq!(tracker.update(&peg(0.011, 0.002)), Outcome::Running);
        assert_eq!(tracker.update(&peg(0.011, 0.002)), Outcome::Success, "held 0.2 s");
    }

    #[test]
    fn fail_marks_instability_once() {
        let mut tracker = SuccessTracker::new(SuccessCriterion::for_task(Task::Grasp));
        assert_eq!(tracker.fail(FailureReason::SimUnstable), Outcome::Failure(FailureReason::SimUnstable));
        assert_eq!(tracker.update(&grasp(0.5)), Outcome::Failure(FailureReason::SimUnstable));
        assert_eq!(FailureReason::SimUnstable.name(), "sim_unstable");
    }
}
