//! Episode seeds. Every stage draws its seeds from its own domain, and the domain sits in the top
//! two bits of the seed, so demonstration, training and evaluation seeds can never coincide.

use crate::Object;
use serde::{Deserialize, Serialize};

/// What a seed is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SeedDomain {
    /// Held-out initial states for choosing hyperparameters and checking convergence; never used
    /// to report a result.
    Validation = 0,
    /// Scenes of recorded demonstrations.
    Demo = 1,
    /// Network initialisation, shuffles and diffusion noise.
    Train = 2,
    /// Held-out initial states of closed-loop evaluation.
    Eval = 3,
}

/// SplitMix64: a fast, well-mixed bijection of 64-bit integers.
fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The seed of episode `index` of `object` in `domain`, from the user's `base` seed.
pub fn episode_seed(domain: SeedDomain, base: u64, object: Object, index: u64) -> u64 {
    let object_tag = Object::ALL.iter().position(|o| *o == object).unwrap_or(0) as u64;
    let mixed = splitmix64(splitmix64(splitmix64(base) ^ object_tag.wrapping_mul(0xD6E8_FEB8_6659_FD93)) ^ index);
    ((domain as u64) << 62) | (mixed >> 2)
}

/// A seed for a whole run in `domain` (training a network, say), from the user's `base` seed.
pub fn run_seed(domain: SeedDomain, base: u64) -> u64 {
    ((domain as u64) << 62) | (splitmix64(splitmix64(base) ^ 0x0005_EED0_FA11) >> 2)
}

/// The domain a seed was drawn from (every seed falls in one of the four).
pub fn seed_domain(seed: u64) -> Option<SeedDomain> {
    match seed >> 62 {
        0 => Some(SeedDomain::Validation),
        1 => Some(SeedDomain::Demo),
        2 => Some(SeedDomain::Train),
        3 => Some(SeedDomain::Eval),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn domains_never_share_a_seed_and_seeds_are_stable() {
        let mut seen = HashSet::new();
        for domain in [SeedDomain::Validation, SeedDomain::Demo, SeedDomain::Train, SeedDomain::Eval] {
            for &object in Object::ALL {
                for index in 0..200 {
                    let seed = episode_seed(domain, 7, object, index);
                    assert_eq!(seed_domain(seed), Some(domain));
                    assert!(seen.insert(seed), "seed {seed} drawn twice");
                }
            }
        }
        assert_eq!(
            episode_seed(SeedDomain::Eval, 7, Object::Eggplant, 3),
            episode_seed(SeedDomain::Eval, 7, Object::Eggplant, 3)
        );
        assert_ne!(
            episode_seed(SeedDomain::Eval, 7, Object::Eggplant, 3),
            episode_seed(SeedDomain::Eval, 8, Object::Eggplant, 3)
        );
    }
}
