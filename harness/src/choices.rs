//! The choices the commands and the sweep share, each defined once: the model size, the encoder
//! a policy is trained on, the pre-training method and the reading of JIF's loss. The command
//! line parses into these and the sweep's configs hold them.

use policies::models::encoder::EncoderConfig;
use policies::models::jif::Objective;
use policies::models::observation::BaselineConfig;
use policies::models::policy::PolicyConfig;
use policies::training::pretrain::Method;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// How large the networks are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ModelSize {
    /// Sized for a 2-core CPU.
    Small,
    /// The paper's sizes (ResNet-18 per view, a wider transformer and U-Net).
    Paper,
}

impl ModelSize {
    pub fn encoder(self) -> EncoderConfig {
        match self {
            Self::Small => EncoderConfig::small(),
            Self::Paper => EncoderConfig::paper(),
        }
    }

    pub fn baseline(self, views: usize, taxels: usize) -> BaselineConfig {
        match self {
            Self::Small => BaselineConfig::small(views, taxels),
            Self::Paper => BaselineConfig::paper(views, taxels),
        }
    }

    pub fn policy(self, obs_dim: usize, action_dim: usize) -> PolicyConfig {
        match self {
            Self::Small => PolicyConfig::small(obs_dim, action_dim),
            Self::Paper => PolicyConfig::paper(obs_dim, action_dim),
        }
    }
}

/// What a policy sees of the scene: `P` names the pre-trained encoder (a folder for a command, an
/// artifact's id in the sweep's cache keys).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderChoice<P = PathBuf> {
    /// The DP baseline: a CNN per view trained end to end with the policy.
    None,
    /// The oracle: no images, the object's pose in the state.
    State,
    /// A pre-trained ViTacT (DP + JIF, DP + TCL).
    Pretrained(P),
}

impl<P> EncoderChoice<P> {
    pub fn pretrained(&self) -> Option<&P> {
        match self {
            Self::Pretrained(p) => Some(p),
            Self::None | Self::State => None,
        }
    }

    /// Whether its images reach a network that trains with the policy: the DP baseline's CNNs
    /// always, a pre-trained encoder when fine-tuned, the oracle never.
    pub fn trains_end_to_end(&self, fine_tune: bool) -> bool {
        match self {
            Self::None => true,
            Self::State => false,
            Self::Pretrained(_) => fine_tune,
        }
    }
}

impl std::str::FromStr for EncoderChoice {
    type Err = std::convert::Infallible;

    /// `none`, `state`, or the folder of a pre-trained encoder.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "none" => Self::None,
            "state" => Self::State,
            dir => Self::Pretrained(PathBuf::from(dir)),
        })
    }
}

/// Whether a pre-trained encoder stays as pre-training left it while its policy trains, or trains
/// with the policy (the DP baseline's CNNs always do).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EncoderTraining {
    /// Policies train on the encoder's cached, standardised latents.
    Frozen,
    /// The encoder trains with the policy, at the DP baseline's end-to-end budget.
    FineTuned,
}

/// Which reading of JIF's loss (see `policies::models::jif::Objective`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum JifObjective {
    /// The paper's equation as written: covariance of the predictions, raw cosine (collapses).
    Literal,
    /// Covariance of the encoder's latents (DynaMo's code), centred cosine, variance floor.
    AntiCollapse,
}

impl JifObjective {
    pub fn objective(self) -> Objective {
        match self {
            Self::Literal => Objective::literal(),
            Self::AntiCollapse => Objective::anti_collapse(),
        }
    }
}

/// The pre-training method, parsed from its name (`Method::name`) with the names listed in `--help`.
pub fn method_parser() -> impl clap::builder::TypedValueParser<Value = Method> {
    use clap::builder::TypedValueParser as _;
    clap::builder::PossibleValuesParser::new(Method::ALL.map(Method::name)).try_map(|name| {
        Method::ALL.into_iter().find(|m| m.name() == name).ok_or_else(|| format!("unknown method `{name}`"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoder_choices_parse_from_the_command_line_and_keep_their_names_in_keys() {
        assert_eq!("none".parse::<EncoderChoice>(), Ok(EncoderChoice::None));
        assert_eq!("state".parse::<EncoderChoice>(), Ok(EncoderChoice::State));
        let dir: EncoderChoice = "/tmp/jif".parse().expect("a folder");
        assert_eq!(dir.pretrained(), Some(&PathBuf::from("/tmp/jif")));
        let key = EncoderChoice::Pretrained("encoders/abc".to_owned());
        assert_eq!(serde_json::to_string(&key).expect("json"), r#"{"pretrained":"encoders/abc"}"#);
        assert_eq!(serde_json::to_string(&EncoderChoice::<String>::State).expect("json"), r#""state""#);
    }
}
