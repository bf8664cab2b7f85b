//! The shared vocabulary of JIF bench: what the tasks, objects and embodiments are called, what an
//! observation and an action hold, and when an episode counts as a success.
//!
//! Everything here is plain data (serde only), so that the simulator, the learning stack and the
//! reports agree on names and units without depending on each other.
//!
//! Units everywhere: metres, kilograms, seconds, radians.

/// Declares a closed set of names with `ALL`, `name()`, `Display` and `FromStr`.
macro_rules! named_enum {
    ($(#[$meta:meta])* $ty:ident, $kind:literal, { $($(#[$vmeta:meta])* $variant:ident => $name:literal),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
        #[serde(rename_all = "snake_case")]
        pub enum $ty { $($(#[$vmeta])* $variant),+ }

        impl $ty {
            /// Every value, in a fixed order.
            pub const ALL: &'static [$ty] = &[$($ty::$variant),+];

            /// The name used on the command line, in files and in the MJCF assets.
            pub fn name(self) -> &'static str {
                match self { $($ty::$variant => $name),+ }
            }
        }

        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl std::str::FromStr for $ty {
            type Err = $crate::NameError;
            fn from_str(s: &str) -> Result<Self, $crate::NameError> {
                Self::ALL.iter().copied().find(|v| v.name() == s).ok_or_else(|| $crate::NameError::Unknown {
                    kind: $kind,
                    given: s.to_owned(),
                    expected: $crate::names::join(Self::ALL),
                })
            }
        }
    };
}

mod files;
pub(crate) mod names;
mod seeds;
mod spec;
mod success;
mod table;

pub use files::{FolderLock, LOCK_FILE, LockError, differing_fields, fingerprint, json_differences, write_atomically};
pub use names::{DemoStyle, Embodiment, NameError, Object, Phase, Task};
pub use seeds::{SeedDomain, episode_seed, run_seed, seed_domain};
pub use spec::{Action, ActionError, ActionSpec, ActionTargets, CONTROL_HZ, CameraName, TactileLayout};
pub use success::{
    FailureReason, GraspCriterion, Outcome, PegCriterion, SuccessCriterion, SuccessTracker, TaskMeasurement,
};
pub use table::{TableError, four_places, header, read_csv, to_csv, write_csv, zero_one};
