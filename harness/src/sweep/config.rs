//! What a sweep runs: presets sized for CI, for this 2-core machine and for the paper, overridden
//! field by field from a TOML file and validated before any work starts.

use crate::choices::{EncoderTraining, JifObjective, ModelSize};
use anyhow::{Result, bail};
use clap::ValueEnum;
use scenarios::{ActionTargets, Object, Task};
use serde::{Deserialize, Serialize};
use std::fmt;

/// The preset files, built into the binary.
const QUICK: &str = include_str!("../../../configs/quick.toml");
const SMOKE: &str = include_str!("../../../configs/smoke.toml");
const PAPER: &str = include_str!("../../../configs/paper.toml");

/// The fewest probe demos: three to fit on (one of them to choose the ridge penalties on) and one
/// to score.
pub const MIN_PROBE_DEMOS: usize = 4;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// Every stage with tiny sizes, for CI (minutes).
    Smoke,
    /// Meaningful curves, 100 trials a cell: about two hours on a 2-core CPU.
    Quick,
    /// The paper's sizes, for a big machine.
    Paper,
}

/// The three methods of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Diffusion policy with a CNN per view trained end to end; no human data.
    Dp,
    /// Diffusion policy on a ViTacT pre-trained by time-contrastive learning on human demos.
    DpTcl,
    /// Diffusion policy on a ViTacT pre-trained by JIF on human demos (the paper's method).
    DpJif,
    /// Oracle: a diffusion policy that sees no images but the object's pose (privileged state).
    /// An upper bound on what perception can give, and a check of everything after it.
    DpState,
}

impl Method {
    /// The paper's name.
    pub fn label(self) -> &'static str {
        match self {
            Method::Dp => "DP",
            Method::DpTcl => "DP + TCL",
            Method::DpJif => "DP + JIF",
            Method::DpState => "DP (state, oracle)",
        }
    }

    /// The name in result files.
    pub fn key(self) -> &'static str {
        match self {
            Method::Dp => "dp",
            Method::DpTcl => "dp_tcl",
            Method::DpJif => "dp_jif",
            Method::DpState => "dp_state",
        }
    }

    /// Whether the method reads privileged state instead of observations.
    pub fn is_oracle(self) -> bool {
        self == Method::DpState
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.key())
    }
}

/// Every field of a sweep. A TOML file may set any of them; the rest come from the preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepConfig {
    pub preset: Preset,
    /// Base seed of demos, training and evaluation (each in its own seed domain).
    pub seed: u64,
    /// Times each cell is trained: its encoder and policy with seeds `seed`, `seed + 1`, ... on
    /// the same demos, each evaluated at the same states. The report pools a cell's seeds and
    /// shows each.
    pub training_seeds: u64,
    /// Side of the camera images, in pixels.
    pub image_size: usize,
    pub methods: Vec<Method>,
    /// Human demonstrations per object for pre-training (all five grasp objects).
    pub human_demos_per_object: usize,
    /// Robot demo counts of the success-vs-demos curve (eggplant).
    pub robot_demos: Vec<usize>,
    /// Robot demos of the policies evaluated on every object (the paper's Table I: 50); 0 leaves
    /// the table out.
    pub generalization_demos: usize,
    /// Objects of the generalization table; the first is the in-distribution object.
    pub objects: Vec<Object>,
    /// Closed-loop trials per cell.
    pub trials: u64,
    /// Evaluate at validation-domain initial states, to choose hyperparameters, instead of the
    /// evaluation states that only report results.
    pub validation_states: bool,
    /// Run the tactile ablation (DP + JIF without vs with touch, on grasp and on peg-in-hole).
    pub tactile_ablation: bool,
    /// Robot demo counts of the tactile ablation on the grasp.
    pub ablation_demos: Vec<usize>,
    /// Robot demo counts of the tactile ablation on peg-in-hole.
    pub peg_ablation_demos: Vec<usize>,
    /// Human peg-in-hole demonstrations for the ablation's pre-training.
    pub human_peg_demos: usize,
    /// `small` (CPU) or `paper` model sizes.
    pub model: ModelSize,
    pub pretrain_steps: u64,
    pub pretrain_batch: usize,
    pub pretrain_lr: f64,
    /// The reading of JIF's loss: `anti_collapse` (the default) or `literal` (the paper's
    /// equation as written, which collapses; see docs/representations.md).
    pub jif_objective: JifObjective,
    /// Give JIF's and TCL's encoders a linear path from the view tokens to the latent, beside the
    /// decoder's queries (`harness pretrain --token-skip`); off by default.
    pub encoder_token_skip: bool,
    /// Share of demonstrations (human and teleop) whose first grasp misses and is retried.
    pub retry_share: f64,
    /// Teleop demos held out for validation (the robot datasets' last episodes), never trained on.
    pub validation_demos: usize,
    /// Teleop demos of the in-distribution object, from validation-domain scenes, that the probe
    /// reads (a third held out for scoring); 0 probes nothing.
    pub probe_demos: usize,
    /// `fine_tuned`: pre-trained encoders train with their policies; `frozen`: the policies train
    /// on their cached latents. For JIF and TCL alike.
    pub encoder_training: EncoderTraining,
    /// With `fine_tuned`: the encoders' learning rate as a share of their policies' (`train_lr`),
    /// in (0, 1]; the DP baseline's CNNs, trained from scratch, always learn at the full rate.
    pub encoder_lr_scale: f64,
    /// Pixels of random shift of the training images of every policy whose encoder learns from
    /// them (the DP baseline's CNNs, fine-tuned encoders); 0 trains on the images as they are.
    pub random_shift: usize,
    /// What the policies predict: `absolute` end-effector targets or the recorded `delta`s.
    pub action_targets: ActionTargets,
    /// Passes over the training frames of a policy on cached latents or state.
    pub train_epochs: u64,
    /// The most training steps of such a policy.
    pub train_steps: u64,
    /// Passes over the training frames of a policy that trains its CNNs end to end (the DP
    /// baseline's, and a fine-tuned encoder's): a step costs several of one on cached latents.
    pub end_to_end_epochs: u64,
    /// The most training steps of such a policy.
    pub end_to_end_steps: u64,
    /// Validations in a row without a better action error that end a policy's training; 0 trains
    /// the whole budget.
    pub patience: u64,
    /// Leave out of policy training the windows that hold a grasp the demo let go of and tried
    /// again, so that policies learn the recovery and not the miss.
    pub skip_failed_grasps: bool,
    pub train_batch: usize,
    pub train_lr: f64,
    /// Rollout GIFs kept per cell.
    pub gifs_per_cell: u64,
    /// Threads for demo generation and evaluation, and encoders or policies made at once.
    pub threads: usize,
}

impl SweepConfig {
    /// A preset, read from its file in `configs/` (built into the binary): quick.toml holds
    /// every field, smoke.toml and paper.toml what they change.
    pub fn preset(preset: Preset) -> Result<Self> {
        let quick: toml::Table = toml::from_str(QUICK)?;
        let overrides = match preset {
            Preset::Quick => return Self::merged(quick, toml::Table::new()),
            Preset::Smoke => SMOKE,
            Preset::Paper => PAPER,
        };
        Self::merged(quick, toml::from_str(overrides)?)
    }

    /// The preset named in `toml` (or `fallback`), with every field the file sets overridden.
    pub fn from_toml(text: &str, fallback: Preset) -> Result<Self> {
        let table: toml::Table = toml::from_str(text)?;
        let preset = match table.get("preset") {
            Some(value) => Preset::deserialize(value.clone())
                .map_err(|e| anyhow::anyhow!("preset: {e} (expected smoke, quick or paper)"))?,
            None => fallback,
        };
        Self::merged(toml::Table::try_from(Self::preset(preset)?)?, table)
    }

    /// `base` with every key of `overrides` replaced, refusing keys `base` lacks; `threads = 0`
    /// becomes this machine's core count.
    fn merged(mut base: toml::Table, overrides: toml::Table) -> Result<Self> {
        for (key, value) in overrides {
            if !base.contains_key(&key) {
                bail!(
                    "unknown config key `{key}`; known keys: {}",
                    base.keys().cloned().collect::<Vec<_>>().join(", ")
                );
            }
            base.insert(key, value);
        }
        let mut config: Self = base.try_into()?;
        if config.threads == 0 {
            config.threads = std::thread::available_parallelism().map_or(2, |n| n.get());
        }
        Ok(config)
    }

    /// Refuses values that cannot run, naming the field.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("image_size", self.image_size as u64),
            ("human_demos_per_object", self.human_demos_per_object as u64),
            ("training_seeds", self.training_seeds),
            ("trials", self.trials),
            ("pretrain_steps", self.pretrain_steps),
            ("train_steps", self.train_steps),
            ("end_to_end_steps", self.end_to_end_steps),
            ("train_batch", self.train_batch as u64),
            ("threads", self.threads as u64),
        ];
        for (name, value) in positive {
            if value == 0 {
                bail!("config `{name}` must be at least 1");
            }
        }
        if !(8..=512).contains(&self.image_size) {
            bail!("config `image_size` {} must be in 8..=512", self.image_size);
        }
        if self.pretrain_batch < 2 {
            bail!("config `pretrain_batch` must be at least 2 (contrastive and covariance terms need pairs)");
        }
        if self.human_demos_per_object.saturating_mul(self.objects.len()) < 2 {
            bail!("config `human_demos_per_object` gives fewer than 2 human demos");
        }
        for (name, lr) in [("pretrain_lr", self.pretrain_lr), ("train_lr", self.train_lr)] {
            if !(lr > 0.0 && lr < 1.0) {
                bail!("config `{name}` {lr} must be in (0, 1)");
            }
        }
        if !(self.encoder_lr_scale > 0.0 && self.encoder_lr_scale <= 1.0) {
            bail!("config `encoder_lr_scale` {} must be in (0, 1]", self.encoder_lr_scale);
        }
        if self.encoder_lr_scale != 1.0 && self.encoder_training == EncoderTraining::Frozen {
            bail!(
                "config `encoder_lr_scale` {} needs `encoder_training = \"fine_tuned\"`: a frozen encoder does not learn",
                self.encoder_lr_scale
            );
        }
        if 4 * self.random_shift > self.image_size {
            bail!(
                "config `random_shift` {} must be at most a quarter of `image_size` {}",
                self.random_shift,
                self.image_size
            );
        }
        if self.random_shift > 0 && self.encoder_training == EncoderTraining::Frozen {
            bail!(
                "config `random_shift` {} needs `encoder_training = \"fine_tuned\"`: frozen encoders' policies train on cached latents, so only DP would see shifted images",
                self.random_shift
            );
        }
        if !(0.0..=1.0).contains(&self.retry_share) {
            bail!("config `retry_share` {} must be in [0, 1]", self.retry_share);
        }
        if self.methods.is_empty() {
            bail!("config `methods` is empty");
        }
        if self.robot_demos.is_empty() || self.robot_demos.contains(&0) {
            bail!("config `robot_demos` must list positive counts");
        }
        for (name, counts) in
            [("ablation_demos", &self.ablation_demos), ("peg_ablation_demos", &self.peg_ablation_demos)]
        {
            if self.tactile_ablation && (counts.is_empty() || counts.contains(&0)) {
                bail!("config `{name}` must list positive counts");
            }
        }
        if self.tactile_ablation && self.human_peg_demos < 2 {
            bail!("config `human_peg_demos` must be at least 2");
        }
        if self.objects.is_empty() {
            bail!("config `objects` is empty");
        }
        if (1..MIN_PROBE_DEMOS).contains(&self.probe_demos) {
            bail!("config `probe_demos` {} must be 0 (no probe) or at least {MIN_PROBE_DEMOS}", self.probe_demos);
        }
        fn twice<T: PartialEq + fmt::Debug>(name: &str, list: &[T]) -> Result<()> {
            match list.iter().enumerate().find(|(i, x)| list[..*i].contains(x)) {
                Some((_, x)) => bail!("config `{name}` lists {x:?} twice"),
                None => Ok(()),
            }
        }
        twice("objects", &self.objects)?;
        twice("methods", &self.methods)?;
        twice("robot_demos", &self.robot_demos)?;
        twice("ablation_demos", &self.ablation_demos)?;
        twice("peg_ablation_demos", &self.peg_ablation_demos)?;
        let bounded = [
            ("human_demos_per_object", self.human_demos_per_object as u64, crate::demos::MAX_PER_OBJECT as u64),
            ("human_peg_demos", self.human_peg_demos as u64, crate::demos::MAX_PER_OBJECT as u64),
            ("trials", self.trials, crate::eval::MAX_TRIALS),
            ("pretrain_steps", self.pretrain_steps, 100_000_000),
            ("train_epochs", self.train_epochs, 1_000_000),
            ("train_steps", self.train_steps, 100_000_000),
            ("end_to_end_epochs", self.end_to_end_epochs, 1_000_000),
            ("end_to_end_steps", self.end_to_end_steps, 100_000_000),
            ("pretrain_batch", self.pretrain_batch as u64, 65_536),
            ("train_batch", self.train_batch as u64, 65_536),
            ("threads", self.threads as u64, crate::MAX_THREADS as u64),
            ("validation_demos", self.validation_demos as u64, 10_000),
            ("probe_demos", self.probe_demos as u64, 10_000),
            ("training_seeds", self.training_seeds, 1_000),
        ];
        for (name, value, max) in bounded {
            if value > max {
                bail!("config `{name}` {value} must be at most {max}");
            }
        }
        let counts = self
            .robot_demos
            .iter()
            .chain(&self.ablation_demos)
            .chain(&self.peg_ablation_demos)
            .chain([&self.generalization_demos]);
        if let Some(count) = counts.copied().find(|&c| c > crate::demos::MAX_PER_OBJECT) {
            bail!("config robot demo count {count} must be at most {}", crate::demos::MAX_PER_OBJECT);
        }
        for &object in &self.objects {
            if Task::Grasp.check_object(object).is_err() {
                bail!("config `objects`: {object} is not a grasp object");
            }
        }
        Ok(())
    }

    /// The seed domain of the closed-loop trials' initial states.
    pub fn evaluation_domain(&self) -> scenarios::SeedDomain {
        if self.validation_states { scenarios::SeedDomain::Validation } else { scenarios::SeedDomain::Eval }
    }

    /// The probe demos held out for scoring: a third, spread over the dataset.
    pub fn probe_test_episodes(&self) -> usize {
        (self.probe_demos / 3).max(1)
    }

    /// The robot demo counts of the tactile ablation on `task`.
    pub fn ablation_demos_of(&self, task: Task) -> &[usize] {
        match task {
            Task::Grasp => &self.ablation_demos,
            Task::Peg => &self.peg_ablation_demos,
        }
    }

    /// The largest robot demo count any policy of `task` needs.
    pub fn robot_demos_needed(&self, task: Task) -> usize {
        let ablation = self.ablation_demos_of(task).iter().copied().max().unwrap_or(1);
        match task {
            Task::Grasp => {
                let curve = self.robot_demos.iter().copied().max().unwrap_or(1);
                let ablation = if self.tactile_ablation { ablation } else { 1 };
                curve.max(self.generalization_demos).max(ablation)
            }
            Task::Peg => ablation,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_validates_and_toml_overrides_fields() {
        for preset in [Preset::Smoke, Preset::Quick, Preset::Paper] {
            let config = SweepConfig::preset(preset).expect("preset parses");
            config.validate().expect("preset is valid");
            assert_eq!(config.preset, preset, "{preset:?}'s file names it");
        }
        // The quick preset trains with `harness train`'s own defaults.
        let quick = SweepConfig::preset(Preset::Quick).expect("quick");
        assert_eq!(
            (quick.train_epochs, quick.train_steps, quick.validation_demos, quick.retry_share),
            (
                crate::train::DEFAULT_EPOCHS,
                crate::train::DEFAULT_MAX_STEPS,
                crate::train::DEFAULT_VALIDATION_EPISODES,
                crate::demos::DEFAULT_RETRY_SHARE
            )
        );
        let paper = SweepConfig::preset(Preset::Paper).expect("paper");
        // The quick preset's cells are scored at 100 trials; the paper preset keeps the paper's 15.
        assert_eq!((quick.trials, paper.trials), (100, 15));
        assert_eq!(paper.threads, std::thread::available_parallelism().map_or(2, |n| n.get()), "0 = every core");
        let config = SweepConfig::from_toml("preset = \"smoke\"\ntrials = 4\nrobot_demos = [1, 2]\n", Preset::Quick)
            .expect("parse");
        assert_eq!((config.preset, config.trials, config.robot_demos.clone()), (Preset::Smoke, 4, vec![1, 2]));
        assert_eq!(config.image_size, SweepConfig::preset(Preset::Smoke).expect("smoke").image_size);
        let round_trip = toml::to_string(&config).expect("to toml");
        assert_eq!(SweepConfig::from_toml(&round_trip, Preset::Quick).expect("reparse"), config);
    }

    #[test]
    fn every_config_file_validates() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let mut files: Vec<_> = std::fs::read_dir(&dir).expect("configs/").map(|e| e.expect("entry").path()).collect();
        files.sort();
        assert!(files.len() >= 5, "{files:?}");
        for file in files {
            let text = std::fs::read_to_string(&file).expect("read");
            let config = SweepConfig::from_toml(&text, Preset::Quick).expect("parses");
            config.validate().unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        }
        let text = std::fs::read_to_string(dir.join("frozen.toml")).expect("read");
        let frozen = SweepConfig::from_toml(&text, Preset::Quick).expect("parses");
        let quick = SweepConfig::preset(Preset::Quick).expect("quick");
        assert_eq!(quick.encoder_training, EncoderTraining::FineTuned, "chosen at validation states");
        assert_eq!(frozen, SweepConfig { encoder_training: EncoderTraining::Frozen, ..quick });
    }

    #[test]
    fn bad_configs_name_what_is_wrong() {
        let err = |text: &str| {
            SweepConfig::from_toml(text, Preset::Smoke).and_then(|c| c.validate()).expect_err(text).to_string()
        };
        assert!(err("trails = 3").contains("unknown config key `trails`"));
        assert!(err("trials = 0").contains("`trials`"));
        assert!(err("train_lr = -1.0").contains("`train_lr`"));
        assert!(err("preset = \"huge\"").contains("preset"));
        assert!(err("objects = [\"peg\"]").contains("not a grasp object"));
        assert!(err("objects = [\"teapot\"]").contains("teapot"));
        assert!(err("image_size = 1024").contains("image_size"));
        assert!(err("robot_demos = [0]").contains("robot_demos"));
        assert!(err("peg_ablation_demos = []").contains("`peg_ablation_demos` must list positive counts"));
        assert!(err("peg_ablation_demos = [3, 3]").contains("`peg_ablation_demos` lists 3 twice"));
        assert!(err("trials = \"many\"").contains("trials"));
        assert!(err("objects = [\"eggplant\", \"eggplant\"]").contains("`objects` lists Eggplant twice"));
        assert!(err("robot_demos = [5, 5]").contains("`robot_demos` lists 5 twice"));
        assert!(err("trials = 9223372036854775807").contains("`trials` 9223372036854775807 must be at most"));
        assert!(err("human_demos_per_object = 9223372036854775807").contains("human_demos_per_object"));
        assert!(err("robot_demos = [9223372036854775807]").contains("must be at most"));
        assert!(err("probe_demos = 3").contains("`probe_demos` 3 must be 0 (no probe) or at least 4"));
        assert!(err("training_seeds = 0").contains("`training_seeds` must be at least 1"));
        assert!(err("training_seeds = 1001").contains("`training_seeds` 1001 must be at most 1000"));
        assert!(err("encoder_lr_scale = 0.0").contains("`encoder_lr_scale` 0 must be in (0, 1]"));
        assert!(err("encoder_lr_scale = 2.0").contains("`encoder_lr_scale` 2 must be in (0, 1]"));
        let frozen = err("encoder_training = \"frozen\"\nencoder_lr_scale = 0.1");
        assert!(frozen.contains("needs `encoder_training = \"fine_tuned\"`"), "{frozen}");
        let wide = err("image_size = 32\nrandom_shift = 9");
        assert!(wide.contains("`random_shift` 9 must be at most a quarter of `image_size` 32"), "{wide}");
        let frozen = err("encoder_training = \"frozen\"\nrandom_shift = 2");
        assert!(frozen.contains("`random_shift` 2 needs `encoder_training = \"fine_tuned\"`"), "{frozen}");
    }
}
