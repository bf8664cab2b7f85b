//! The sweep's grid: the evaluation cells and the artifacts (datasets, encoders, policies) they
//! need, each named by a hash of everything that decides its content.

use super::config::{Method, SweepConfig};
use crate::choices::{EncoderChoice, EncoderTraining, JifObjective, ModelSize};
use crate::demos::DemoSet;
use crate::train::Budget;
use anyhow::{Context, Result};
use datasets::Dataset;
use policies::training::pretrain::Method as PretrainMethod;
use scenarios::{DemoStyle, Object, SeedDomain, Task};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A fingerprint of the sources, assets and locked dependencies that made this binary.
pub const CODE_FINGERPRINT: &str = env!("JIF_CODE_FINGERPRINT");

/// One evaluation cell: a method's policy, with or without touch, trained on `demos` robot demos
/// with one of the config's training seeds and evaluated on one task and object.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Cell {
    pub method: Method,
    pub tactile: bool,
    pub task: Task,
    pub object: Object,
    pub demos: usize,
    /// Which training seed (0 to `training_seeds` - 1): its encoder and policy train with the
    /// config's seed plus this. Left out of the files when 0, so that one seed's files read as
    /// they always have.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub training_seed: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl Cell {
    /// A cell of the first training seed.
    pub fn new(method: Method, tactile: bool, task: Task, object: Object, demos: usize) -> Self {
        Self { method, tactile, task, object, demos, training_seed: 0 }
    }

    pub fn id(&self) -> String {
        let touch = if self.tactile { "touch" } else { "notouch" };
        let seed = if self.training_seed == 0 { String::new() } else { format!("-seed{}", self.training_seed) };
        format!("{}-{touch}-{}-{}-{}{seed}", self.method, self.task, self.object, self.demos)
    }

    /// The cell its training seeds are pooled under: the same one with the first seed.
    pub fn pooled(&self) -> Self {
        Self { training_seed: 0, ..self.clone() }
    }

    pub fn file_name(&self) -> String {
        format!("{}.json", self.id())
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderKey {
    pub method: PretrainMethod,
    pub data: String,
    pub tactile: bool,
    pub steps: u64,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    pub model: ModelSize,
    /// JIF's loss (TCL ignores it).
    pub objective: JifObjective,
    /// A linear path from the view tokens to the latent; left out of the key when off, so that
    /// the keys of sweeps from before it stay.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub token_skip: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyKey {
    /// What the cells call it, for progress messages.
    pub label: String,
    /// The encoder artifact's id when pre-trained.
    pub encoder: EncoderChoice<String>,
    /// Whether a pre-trained encoder trains with the policy.
    #[serde(default)]
    pub fine_tune: bool,
    /// A fine-tuned encoder's learning rate as a share of the policy's; left out of the key at 1,
    /// so that the keys of sweeps from before it stay.
    #[serde(
        default = "policies::training::policy::full_rate",
        skip_serializing_if = "policies::training::policy::is_full_rate"
    )]
    pub encoder_lr_scale: f64,
    /// Pixels of random shift of the training images; left out of the key at 0, as before it
    /// existed.
    #[serde(default, skip_serializing_if = "policies::training::policy::is_unshifted")]
    pub random_shift: usize,
    pub data: String,
    pub demos: usize,
    pub tactile: bool,
    pub action_targets: scenarios::ActionTargets,
    pub budget: crate::train::Budget,
    /// The robot dataset's last episodes, held out for validation.
    pub validation_episodes: usize,
    pub patience: u64,
    #[serde(default)]
    pub skip_failed_grasps: bool,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    pub model: ModelSize,
}

impl PolicyKey {
    /// Whether its CNNs or its encoder train with the policy, each step dearer than one on cached
    /// features or state.
    pub fn trains_end_to_end(&self) -> bool {
        self.encoder.trains_end_to_end(self.fine_tune)
    }
}

/// Something a cell needs, made once and cached under `<cache>/<kind>/<hash>`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Artifact {
    Demos(DemoSet),
    Encoder(EncoderKey),
    Policy(PolicyKey),
}

impl Artifact {
    /// The key with the code's version and fingerprint (see build.rs), as hashed and as written
    /// beside the artifact: other code never reuses it.
    pub fn key_json(&self) -> serde_json::Value {
        self.key_json_of(CODE_FINGERPRINT)
    }

    fn key_json_of(&self, code: &str) -> serde_json::Value {
        serde_json::json!({ "jif_bench": env!("CARGO_PKG_VERSION"), "code": code, "artifact": self })
    }

    pub fn hash(&self) -> String {
        Self::hash_of(&self.key_json())
    }

    fn hash_of(key: &serde_json::Value) -> String {
        format!("{:016x}", scenarios::fingerprint(key.to_string().as_bytes()))
    }

    fn kind(&self) -> &'static str {
        match self {
            Artifact::Demos(_) => "demos",
            Artifact::Encoder(_) => "encoders",
            Artifact::Policy(_) => "policies",
        }
    }

    /// 0 for demos, 1 for encoders, 2 for policies: the order they are made in.
    pub fn stage(&self) -> u8 {
        match self {
            Artifact::Demos(_) => 0,
            Artifact::Encoder(_) => 1,
            Artifact::Policy(_) => 2,
        }
    }

    pub fn dir(&self, cache: &Path) -> PathBuf {
        cache.join(self.kind()).join(self.hash())
    }

    pub fn label(&self) -> String {
        match self {
            Artifact::Demos(d) => format!("{} {} demos x{}", d.style, d.task, d.per_object),
            Artifact::Encoder(e) => format!("{} encoder{}", e.method.name(), if e.tactile { " + touch" } else { "" }),
            Artifact::Policy(p) => format!("policy {}", p.label),
        }
    }

    /// Whether the cached artifact is complete (its last file is written).
    pub fn is_complete(&self, cache: &Path) -> bool {
        let dir = self.dir(cache);
        match self {
            Artifact::Demos(_) => Dataset::open(&dir).is_ok(),
            Artifact::Encoder(_) => dir.join("encoder.safetensors").exists(),
            Artifact::Policy(_) => dir.join("policy.safetensors").exists(),
        }
    }

    fn parents(&self) -> Vec<&String> {
        match self {
            Artifact::Demos(_) => vec![],
            Artifact::Encoder(e) => vec![&e.data],
            Artifact::Policy(p) => p.encoder.pretrained().into_iter().chain(std::iter::once(&p.data)).collect(),
        }
    }
}

/// The cells of a sweep and every artifact they need.
#[derive(Debug)]
pub struct Plan {
    /// Sorted, so that the shard slices and the reports are deterministic.
    pub cells: Vec<Cell>,
    artifacts: BTreeMap<String, Artifact>,
    policies: BTreeMap<Cell, String>,
    human_grasp: String,
    latent_encoder: Option<String>,
    probes: Option<Probes>,
}

/// What the sweep's probe reads: teleop demos of the in-distribution object drawn from the
/// validation domain, which nothing trains on, and the representations of the grasp comparison
/// (its encoders without touch, and the DP baseline's CNNs at the table's demo count).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Probes {
    /// The probe dataset's artifact.
    pub data: String,
    /// (name, encoder artifact).
    pub encoders: Vec<(String, String)>,
    /// (name, policy artifact).
    pub policies: Vec<(String, String)>,
}

impl Plan {
    pub fn new(config: &SweepConfig) -> Self {
        let mut first_seed = BTreeSet::new();
        let in_distribution = config.objects[0];
        for &method in &config.methods {
            for &demos in &config.robot_demos {
                first_seed.insert(Cell::new(method, false, Task::Grasp, in_distribution, demos));
            }
            if config.generalization_demos > 0 {
                for &object in &config.objects {
                    first_seed.insert(Cell::new(method, false, Task::Grasp, object, config.generalization_demos));
                }
            }
        }
        if config.tactile_ablation {
            for (task, object) in [(Task::Grasp, in_distribution), (Task::Peg, Object::Peg)] {
                for tactile in [false, true] {
                    for &demos in config.ablation_demos_of(task) {
                        first_seed.insert(Cell::new(Method::DpJif, tactile, task, object, demos));
                    }
                }
            }
        }
        let cells: BTreeSet<Cell> = (0..config.training_seeds)
            .flat_map(|training_seed| first_seed.iter().map(move |c| Cell { training_seed, ..c.clone() }))
            .collect();
        let mut artifacts = BTreeMap::new();
        let mut add = |artifact: Artifact| {
            let hash = artifact.hash();
            artifacts.entry(hash.clone()).or_insert(artifact);
            hash
        };
        let demos_from = |seed_domain, style, task, objects: Vec<Object>, per_object| {
            Artifact::Demos(DemoSet {
                style,
                task,
                objects,
                per_object,
                seed: config.seed,
                seed_domain,
                image_size: config.image_size,
                retry_share: config.retry_share,
            })
        };
        let demos = |style, task, objects, per_object| demos_from(SeedDomain::Demo, style, task, objects, per_object);
        let human_grasp =
            add(demos(DemoStyle::Human, Task::Grasp, config.objects.clone(), config.human_demos_per_object));
        let human_peg = add(demos(DemoStyle::Human, Task::Peg, vec![Object::Peg], config.human_peg_demos));
        // The robot datasets end in the validation episodes, which no policy trains on.
        let robot = |task| config.robot_demos_needed(task) + config.validation_demos;
        let robot_grasp = add(demos(DemoStyle::Teleop, Task::Grasp, vec![in_distribution], robot(Task::Grasp)));
        let robot_peg = add(demos(DemoStyle::Teleop, Task::Peg, vec![Object::Peg], robot(Task::Peg)));
        let mut encoder = |method: PretrainMethod, data: &String, tactile: bool, training_seed: u64| {
            add(Artifact::Encoder(EncoderKey {
                method,
                data: data.clone(),
                tactile,
                steps: config.pretrain_steps,
                batch: config.pretrain_batch,
                lr: config.pretrain_lr,
                seed: config.seed.wrapping_add(training_seed),
                model: config.model,
                // TCL's encoder does not depend on it; one key for it either way.
                objective: if method == PretrainMethod::Jif {
                    config.jif_objective
                } else {
                    JifObjective::AntiCollapse
                },
                token_skip: config.encoder_token_skip,
            }))
        };
        let mut encoders = BTreeMap::new();
        for cell in &cells {
            let human = if cell.task == Task::Peg { &human_peg } else { &human_grasp };
            let choice = match cell.method {
                Method::Dp => EncoderChoice::None,
                Method::DpState => EncoderChoice::State,
                Method::DpTcl => {
                    EncoderChoice::Pretrained(encoder(PretrainMethod::Tcl, human, cell.tactile, cell.training_seed))
                }
                Method::DpJif => {
                    EncoderChoice::Pretrained(encoder(PretrainMethod::Jif, human, cell.tactile, cell.training_seed))
                }
            };
            encoders.insert(cell.clone(), choice);
        }
        let latent_encoder =
            config.methods.contains(&Method::DpJif).then(|| encoder(PretrainMethod::Jif, &human_grasp, false, 0));
        let mut policies = BTreeMap::new();
        let end_to_end = Budget::Epochs { epochs: config.end_to_end_epochs, max_steps: config.end_to_end_steps };
        for cell in &cells {
            let data = if cell.task == Task::Peg { &robot_peg } else { &robot_grasp };
            let fine_tune =
                encoders[cell].pretrained().is_some() && config.encoder_training == EncoderTraining::FineTuned;
            let end_to_end_cell = encoders[cell].trains_end_to_end(fine_tune);
            let touch = if cell.tactile { " + touch" } else { "" };
            let seed = if cell.training_seed == 0 { String::new() } else { format!(" seed {}", cell.training_seed) };
            let key = PolicyKey {
                label: format!("{}{touch} {} x{}{seed}", cell.method.label(), cell.task, cell.demos),
                encoder: encoders[cell].clone(),
                fine_tune,
                encoder_lr_scale: if fine_tune { config.encoder_lr_scale } else { 1.0 },
                random_shift: if end_to_end_cell { config.random_shift } else { 0 },
                data: data.clone(),
                demos: cell.demos,
                tactile: cell.tactile,
                action_targets: config.action_targets,
                // A step that trains CNNs costs several of one on cached latents.
                budget: if end_to_end_cell {
                    end_to_end
                } else {
                    Budget::Epochs { epochs: config.train_epochs, max_steps: config.train_steps }
                },
                validation_episodes: config.validation_demos,
                patience: config.patience,
                skip_failed_grasps: config.skip_failed_grasps,
                batch: config.train_batch,
                lr: config.train_lr,
                seed: config.seed.wrapping_add(cell.training_seed),
                model: config.model,
            };
            policies.insert(cell.clone(), add(Artifact::Policy(key)));
        }
        // The object table's policies, or the curve's most trained when there is no table.
        let probed_demos = match config.generalization_demos {
            0 => config.robot_demos.iter().copied().max().unwrap_or(1),
            demos => demos,
        };
        let in_table = |method| Cell::new(method, false, Task::Grasp, in_distribution, probed_demos);
        // The learned representations of the grasp comparison; the probe runs when there is one.
        let mut probed = Probes::default();
        for &method in &config.methods {
            let cell = in_table(method);
            match method {
                Method::DpJif | Method::DpTcl => {
                    if let Some(EncoderChoice::Pretrained(id)) = encoders.get(&cell) {
                        let name = method.label().trim_start_matches("DP + ");
                        probed.encoders.push((name.to_owned(), id.clone()));
                        // What the policy ended with, beside what pre-training gave it.
                        if config.encoder_training == EncoderTraining::FineTuned {
                            probed.policies.push((format!("{name}, fine-tuned"), policies[&cell].clone()));
                        }
                    }
                }
                Method::Dp => probed.policies.push(("DP's CNNs".to_owned(), policies[&cell].clone())),
                Method::DpState => {}
            }
        }
        let mut probes = None;
        if config.probe_demos > 0 && !(probed.encoders.is_empty() && probed.policies.is_empty()) {
            let set = demos_from(
                SeedDomain::Validation,
                DemoStyle::Teleop,
                Task::Grasp,
                vec![in_distribution],
                config.probe_demos,
            );
            probes = Some(Probes { data: add(set), ..probed });
        }
        Self { cells: cells.into_iter().collect(), artifacts, policies, human_grasp, latent_encoder, probes }
    }

    pub fn artifact(&self, id: &str) -> Result<&Artifact> {
        self.artifacts.get(id).with_context(|| format!("no artifact {id} in the plan"))
    }

    /// The policy a cell evaluates.
    pub fn policy_of(&self, cell: &Cell) -> String {
        self.policies.get(cell).cloned().unwrap_or_default()
    }

    /// An artifact and everything it is made from, dependencies first.
    pub fn lineage(&self, id: &str) -> Result<Vec<&Artifact>> {
        let artifact = self.artifact(id)?;
        let mut chain = Vec::new();
        for parent in artifact.parents() {
            for a in self.lineage(parent)? {
                if !chain.contains(&a) {
                    chain.push(a);
                }
            }
        }
        chain.push(artifact);
        Ok(chain)
    }

    pub fn human_grasp_data(&self) -> String {
        self.human_grasp.clone()
    }

    /// The representations the sweep probes, and on which data; None when it probes nothing.
    pub fn probes(&self) -> Option<&Probes> {
        self.probes.as_ref()
    }

    /// The JIF encoder (no touch, grasp human demos) whose latents the latent figure shows.
    pub fn latent_encoder(&self) -> Option<String> {
        self.latent_encoder.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::config::Preset;

    #[test]
    fn cells_are_shared_between_figures_and_artifacts_change_with_their_config() {
        let quick = SweepConfig::preset(Preset::Quick).expect("quick");
        let config = SweepConfig { encoder_training: EncoderTraining::Frozen, ..quick };
        let plan = Plan::new(&config);
        // Curve: 4 methods (the oracle too) x 5 counts; table: 4 x 4 more objects; ablation: 2
        // tasks x 2 touch conditions x 1 count, less the grasp cell without touch in the curve.
        assert_eq!(plan.cells.len(), 20 + 16 + 3);
        // The peg's ablation runs at its own count (the paper's 100), not the grasp's 20.
        for tactile in [false, true] {
            assert!(plan.cells.contains(&Cell::new(Method::DpJif, tactile, Task::Peg, Object::Peg, 100)));
            assert!(plan.cells.contains(&Cell::new(Method::DpJif, tactile, Task::Grasp, Object::Eggplant, 20)));
            assert!(!plan.cells.contains(&Cell::new(Method::DpJif, tactile, Task::Peg, Object::Peg, 20)));
        }
        assert_eq!(config.robot_demos_needed(Task::Peg), 100);
        let of = |method| {
            let cell = Cell::new(method, false, Task::Grasp, Object::Eggplant, 50);
            plan.policy_of(&cell)
        };
        assert_ne!(of(Method::Dp), of(Method::DpState), "the oracle and DP, both without encoder, differ");
        let budget = |method| match plan.artifact(&of(method)) {
            Ok(Artifact::Policy(key)) => key.budget,
            other => panic!("{method} has no policy: {other:?}"),
        };
        let end_to_end = Budget::Epochs { epochs: config.end_to_end_epochs, max_steps: config.end_to_end_steps };
        assert_eq!(budget(Method::Dp), end_to_end, "DP trains its CNNs end to end");
        let cached = Budget::Epochs { epochs: config.train_epochs, max_steps: config.train_steps };
        assert_eq!(budget(Method::DpJif), cached);
        assert_eq!(budget(Method::DpState), cached);
        // Fine-tuned encoders train at the end-to-end budget; the other methods' policies are the
        // same artifacts either way.
        let tuned = Plan::new(&SweepConfig { encoder_training: EncoderTraining::FineTuned, ..config.clone() });
        let key_of = |plan: &Plan, method| {
            let cell = Cell::new(method, false, Task::Grasp, Object::Eggplant, 50);
            match plan.artifact(&plan.policy_of(&cell)) {
                Ok(Artifact::Policy(key)) => key.clone(),
                other => panic!("{method} has no policy: {other:?}"),
            }
        };
        for method in [Method::DpJif, Method::DpTcl] {
            let (frozen, fine_tuned) = (key_of(&plan, method), key_of(&tuned, method));
            assert_eq!((frozen.fine_tune, frozen.budget), (false, cached));
            assert_eq!((fine_tuned.fine_tune, fine_tuned.budget), (true, end_to_end));
            assert_eq!(frozen.encoder, fine_tuned.encoder, "the same pre-trained encoder");
        }
        for method in [Method::Dp, Method::DpState] {
            assert_eq!(key_of(&plan, method), key_of(&tuned, method));
            assert!(!key_of(&tuned, method).fine_tune);
        }
        // A gentler encoder rate reaches the fine-tuned encoders' policies alone; at the full
        // rate it stays out of the key, so sweeps from before it keep their artifacts.
        let gentle = Plan::new(&SweepConfig {
            encoder_training: EncoderTraining::FineTuned,
            encoder_lr_scale: 0.1,
            ..config.clone()
        });
        for method in [Method::DpJif, Method::DpTcl] {
            assert_eq!(key_of(&gentle, method).encoder_lr_scale, 0.1);
            let cell = Cell::new(method, false, Task::Grasp, Object::Eggplant, 50);
            assert_ne!(gentle.policy_of(&cell), tuned.policy_of(&cell), "another policy artifact");
            let json = serde_json::to_string(&key_of(&tuned, method)).expect("json");
            assert!(!json.contains("encoder_lr_scale"), "{json}");
        }
        for method in [Method::Dp, Method::DpState] {
            assert_eq!(key_of(&gentle, method), key_of(&tuned, method));
        }
        // A random shift reaches every policy whose encoder learns from the images (DP's, the
        // fine-tuned encoders'), not the oracle's; at 0 it stays out of the key.
        let shifted =
            Plan::new(&SweepConfig { encoder_training: EncoderTraining::FineTuned, random_shift: 2, ..config.clone() });
        for method in [Method::Dp, Method::DpJif, Method::DpTcl] {
            let (with, without) = (key_of(&shifted, method), key_of(&tuned, method));
            assert_eq!(with.random_shift, 2);
            assert_eq!(PolicyKey { random_shift: 0, ..with }, without, "only the shift differs");
            assert!(!serde_json::to_string(&without).expect("json").contains("random_shift"));
        }
        assert_eq!(key_of(&shifted, Method::DpState), key_of(&tuned, Method::DpState));
        // The token path reaches both pre-trained encoders, and so their policies; off, it stays
        // out of the encoder's key.
        let skip = Plan::new(&SweepConfig { encoder_token_skip: true, ..config.clone() });
        for method in [Method::DpJif, Method::DpTcl] {
            let encoder_of = |plan: &Plan| match key_of(plan, method).encoder {
                EncoderChoice::Pretrained(id) => match plan.artifact(&id) {
                    Ok(Artifact::Encoder(key)) => key.clone(),
                    other => panic!("{method}'s encoder is not an encoder: {other:?}"),
                },
                other => panic!("{method} has no pre-trained encoder: {other:?}"),
            };
            let (with, without) = (encoder_of(&skip), encoder_of(&plan));
            assert!(with.token_skip && !without.token_skip);
            assert_eq!(EncoderKey { token_skip: false, ..with }, without, "only the path differs");
            assert!(!serde_json::to_string(&without).expect("json").contains("token_skip"));
            assert_ne!(key_of(&skip, method).encoder, key_of(&plan, method).encoder, "another encoder");
        }
        for method in [Method::Dp, Method::DpState] {
            assert_eq!(key_of(&skip, method), key_of(&plan, method));
        }
        let cell = plan.cells.iter().find(|c| c.method == Method::DpJif).expect("a DP + JIF cell");
        let lineage = plan.lineage(&plan.policy_of(cell)).expect("lineage");
        // Every artifact comes after the artifacts it is made from.
        let position = |id: &str| lineage.iter().position(|a| plan.artifact(id).is_ok_and(|p| p == *a));
        for (i, artifact) in lineage.iter().enumerate() {
            assert!(artifact.parents().into_iter().all(|p| position(p).is_some_and(|at| at < i)));
        }
        assert_eq!(lineage.len(), 4, "robot demos, human demos, encoder, policy");
        let other = Plan::new(&SweepConfig { train_steps: 501, ..config.clone() });
        assert_ne!(plan.policy_of(cell), other.policy_of(cell), "a changed config is never served a stale policy");
        let same_encoder =
            |p: &Plan| p.lineage(&p.policy_of(cell)).expect("l").iter().map(|a| a.hash()).collect::<Vec<_>>();
        assert_eq!(
            same_encoder(&plan)[..same_encoder(&plan).len() - 1],
            same_encoder(&other)[..same_encoder(&other).len() - 1]
        );
        // Other code never reuses an artifact: the key carries the code's fingerprint.
        let policy = plan.artifact(&plan.policy_of(cell)).expect("policy");
        assert_eq!(policy.key_json()["code"], CODE_FINGERPRINT);
        assert!(CODE_FINGERPRINT.len() == 16 && CODE_FINGERPRINT.chars().all(|c| c.is_ascii_hexdigit()));
        let changed = Artifact::hash_of(&policy.key_json_of("0000000000000000"));
        assert_ne!(changed, policy.hash(), "changed code, same cache entry");
    }

    #[test]
    fn each_training_seed_retrains_encoders_and_policies_on_the_same_demos() {
        let quick = SweepConfig::preset(Preset::Quick).expect("quick");
        let one = Plan::new(&quick);
        let two = Plan::new(&SweepConfig { training_seeds: 2, ..quick.clone() });
        assert_eq!(two.cells.len(), 2 * one.cells.len());
        let key = |plan: &Plan, cell: &Cell| match plan.artifact(&plan.policy_of(cell)) {
            Ok(Artifact::Policy(key)) => key.clone(),
            other => panic!("{} has no policy: {other:?}", cell.id()),
        };
        for first in &one.cells {
            assert_eq!(two.policy_of(first), one.policy_of(first), "the first seed is the one-seed sweep's");
            let second = Cell { training_seed: 1, ..first.clone() };
            assert_eq!(second.id(), format!("{}-seed1", first.id()));
            let (a, b) = (key(&two, first), key(&two, &second));
            assert_eq!((b.seed, &b.data, b.demos), (a.seed + 1, &a.data, a.demos), "{}", second.id());
            match (&a.encoder, &b.encoder) {
                (EncoderChoice::Pretrained(x), EncoderChoice::Pretrained(y)) => {
                    let (Ok(Artifact::Encoder(x)), Ok(Artifact::Encoder(y))) = (two.artifact(x), two.artifact(y))
                    else {
                        panic!("not encoders")
                    };
                    assert_eq!(EncoderKey { seed: x.seed + 1, ..x.clone() }, *y, "only the seed differs");
                }
                (x, y) => assert_eq!(x, y),
            }
        }
        // The probe and the latent figure read the first seed's artifacts.
        assert_eq!(two.probes(), one.probes());
        assert_eq!(two.latent_encoder(), one.latent_encoder());
    }

    #[test]
    fn a_sweep_without_the_object_table_probes_its_curves_most_trained_policies() {
        let quick = SweepConfig::preset(Preset::Quick).expect("quick");
        let config =
            SweepConfig { generalization_demos: 0, robot_demos: vec![5, 10], tactile_ablation: false, ..quick };
        let plan = Plan::new(&config);
        assert_eq!(plan.cells.len(), 4 * 2, "the curve alone");
        assert!(plan.cells.iter().all(|c| c.object == Object::Eggplant));
        let probes = plan.probes().expect("probes");
        let dp = Cell::new(Method::Dp, false, Task::Grasp, Object::Eggplant, 10);
        assert!(probes.policies.contains(&("DP's CNNs".to_owned(), plan.policy_of(&dp))), "{probes:?}");
    }

    #[test]
    fn the_code_fingerprint_covers_every_crate_that_makes_artifacts() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let manifest = |dir: &str| -> toml::Table {
            let text = std::fs::read_to_string(root.join(dir).join("Cargo.toml")).expect("Cargo.toml");
            toml::from_str(&text).expect("parses")
        };
        let workspace = manifest(".");
        let members: Vec<String> = workspace["workspace"]["members"]
            .as_array()
            .expect("members")
            .iter()
            .filter_map(|m| m.as_str().map(str::to_owned))
            .collect();
        // The workspace crates the harness runs, found through each one's dependencies.
        let mut used = vec!["harness".to_owned()];
        let mut i = 0;
        while let Some(name) = used.get(i).cloned() {
            if let Some(deps) = manifest(&name).get("dependencies").and_then(|d| d.as_table()) {
                for dep in deps.keys().filter(|d| members.contains(d)) {
                    if !used.contains(dep) {
                        used.push(dep.clone());
                    }
                }
            }
            i += 1;
        }
        let build = std::fs::read_to_string(root.join("harness/build.rs")).expect("build.rs");
        // `reports` only computes statistics of result rows; it makes no artifact.
        for name in used.iter().filter(|n| !["harness", "reports"].contains(&n.as_str())) {
            assert!(build.contains(&format!("\"../{name}/src\"")), "build.rs does not fingerprint {name}");
        }
        assert!(used.iter().any(|n| n == "kernels"), "found through policies: {used:?}");
    }

    #[test]
    fn the_probe_reads_validation_scenes_that_nothing_trains_on() {
        let quick = SweepConfig::preset(Preset::Quick).expect("quick");
        let config = SweepConfig { encoder_training: EncoderTraining::Frozen, ..quick };
        let plan = Plan::new(&config);
        let probes = plan.probes().expect("the quick preset probes");
        match plan.artifact(&probes.data) {
            Ok(Artifact::Demos(set)) => {
                assert_eq!(set.seed_domain, SeedDomain::Validation);
                assert_eq!(
                    (set.style, set.per_object, set.objects.clone()),
                    (DemoStyle::Teleop, 60, vec![Object::Eggplant])
                );
            }
            other => panic!("the probe data is not a dataset: {other:?}"),
        }
        let trained_on: Vec<&String> = plan.artifacts.values().flat_map(Artifact::parents).collect();
        assert!(!trained_on.contains(&&probes.data), "no encoder or policy is made from the probe's data");
        let names: Vec<&str> = probes.encoders.iter().chain(&probes.policies).map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["TCL", "JIF", "DP's CNNs"]);
        let tuned = Plan::new(&SweepConfig { encoder_training: EncoderTraining::FineTuned, ..config.clone() });
        let probes = tuned.probes().expect("probes");
        let names: Vec<&str> = probes.encoders.iter().chain(&probes.policies).map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["TCL", "JIF", "DP's CNNs", "TCL, fine-tuned", "JIF, fine-tuned"]);
        assert!(Plan::new(&SweepConfig { probe_demos: 0, ..config.clone() }).probes().is_none());
        // The oracle alone has nothing learned to probe: no probe, and no probe dataset.
        let oracle = Plan::new(&SweepConfig { methods: vec![Method::DpState], ..config });
        assert!(oracle.probes().is_none());
        assert!(
            !oracle
                .artifacts
                .values()
                .any(|a| matches!(a, Artifact::Demos(d) if d.seed_domain == SeedDomain::Validation))
        );
    }
}
