//! Names of tasks, objects and embodiments, as written on the command line, in files and in MJCF.

use std::fmt;

/// An unknown name, or a name that does not belong with another.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    #[error("unknown {kind} `{given}` (expected one of: {expected})")]
    Unknown { kind: &'static str, given: String, expected: String },
    #[error("object `{object}` is not part of task `{task}` (its objects: {expected})")]
    ObjectNotInTask { task: Task, object: Object, expected: String },
}

named_enum!(
    /// A manipulation task of the paper.
    Task, "task", {
        /// Grasp an arbitrarily oriented object on the table and lift it.
        Grasp => "grasp",
        /// Pick up a cube peg and insert it into a fixture's square hole.
        Peg => "peg",
    }
);

named_enum!(
    /// An object on the table. The first five are the paper's grasp objects; `Peg` is the peg of
    /// the peg-in-hole task.
    Object, "object", {
        Eggplant => "eggplant",
        Banana => "banana",
        Lego => "lego",
        Screwdriver => "screwdriver",
        Hammer => "hammer",
        Peg => "peg",
    }
);

named_enum!(
    /// Who acts in the scene.
    Embodiment, "embodiment", {
        /// The parallel gripper with tactile pads (teleoperated robot demonstrations, policies).
        Robot => "robot",
        /// The human hand with tactile fingertip caps (action-free human demonstrations).
        Human => "human",
    }
);

named_enum!(
    /// The phase of a demonstration frame: metadata for the latent-space pictures, never a
    /// training input. Grasp: pre-grasp, grasp, post-grasp; peg-in-hole: reach, transport, insertion.
    Phase, "phase", {
        PreGrasp => "pre_grasp",
        Grasp => "grasp",
        PostGrasp => "post_grasp",
        Reach => "reach",
        Transport => "transport",
        Insertion => "insertion",
    }
);

named_enum!(
    /// How a demonstration is made: by a person's hand (observations only, as the paper's human
    /// demos) or by teleoperating the robot (observations and actions).
    DemoStyle, "demo style", {
        Human => "human",
        Teleop => "teleop",
    }
);

impl DemoStyle {
    /// The embodiment that performs demos of this style.
    pub fn embodiment(self) -> Embodiment {
        match self {
            DemoStyle::Human => Embodiment::Human,
            DemoStyle::Teleop => Embodiment::Robot,
        }
    }
}

impl Task {
    /// The objects this task is played with; the first is its default.
    pub fn objects(self) -> &'static [Object] {
        match self {
            Task::Grasp => &Object::GRASPABLE,
            Task::Peg => &[Object::Peg],
        }
    }

    /// Checks that `object` belongs to this task.
    pub fn check_object(self, object: Object) -> Result<(), NameError> {
        if self.objects().contains(&object) {
            Ok(())
        } else {
            Err(NameError::ObjectNotInTask { task: self, object, expected: join(self.objects()) })
        }
    }
}

impl Object {
    /// The paper's five grasp objects, in the column order of its Table I.
    pub const GRASPABLE: [Object; 5] =
        [Object::Eggplant, Object::Banana, Object::Lego, Object::Screwdriver, Object::Hammer];
}

pub(crate) fn join<T: fmt::Display>(values: &[T]) -> String {
    values.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_strings_and_serde() {
        for object in Object::ALL {
            assert_eq!(object.name().parse::<Object>(), Ok(*object));
            let json = serde_json::to_string(object).expect("serialise");
            assert_eq!(json, format!("\"{}\"", object.name()));
        }
        assert_eq!("peg".parse::<Task>(), Ok(Task::Peg));
        assert_eq!("human".parse::<Embodiment>(), Ok(Embodiment::Human));
    }

    #[test]
    fn unknown_name_lists_the_alternatives() {
        let err = "apple".parse::<Object>().expect_err("apple is not an object");
        assert_eq!(
            err.to_string(),
            "unknown object `apple` (expected one of: eggplant, banana, lego, screwdriver, hammer, peg)"
        );
    }

    #[test]
    fn objects_belong_to_their_task() {
        assert!(Task::Grasp.check_object(Object::Hammer).is_ok());
        assert!(Task::Peg.check_object(Object::Peg).is_ok());
        let err = Task::Grasp.check_object(Object::Peg).expect_err("the peg is not graspable here");
        assert!(matches!(err, NameError::ObjectNotInTask { task: Task::Grasp, object: Object::Peg, .. }));
        assert!(Task::Peg.check_object(Object::Banana).is_err());
    }
}
