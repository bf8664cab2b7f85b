//! The sweep's report, built from finished cells alone: trials.csv, summary.csv, the figures,
//! generalization.md and report.md. One sweep folder or several shards give the same files.

use super::config::{Method, SweepConfig};
use super::grid::{Cell, Plan};
use super::plots::{Panel, Series, write_figure};
use super::{CellResult, Timings};
use crate::choices::EncoderTraining;
use crate::eval::Trial;
use anyhow::{Context, Result, bail};
use reports::Tally;
use scenarios::{FailureReason, Object, Task};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The paper's real-robot Table I (success rates in %, 16 trials, 50 robot demos).
const PAPER_TABLE: [(&str, [f64; 5]); 3] = [
    ("DP", [25.0, 37.5, 43.8, 12.5, 31.3]),
    ("DP + TCL", [56.3, 62.5, 62.5, 50.0, 56.3]),
    ("DP + JIF", [68.8, 68.8, 68.8, 50.0, 43.8]),
];
const PAPER_OBJECTS: [Object; 5] =
    [Object::Eggplant, Object::Banana, Object::Lego, Object::Screwdriver, Object::Hammer];

/// The file of a result folder that names the build that made its results.
pub const CODE_FILE: &str = "code.txt";

/// What [`CODE_FILE`] holds for this build: the version and the code fingerprint.
pub fn code() -> String {
    format!("{} {}\n", env!("CARGO_PKG_VERSION"), super::grid::CODE_FINGERPRINT)
}

/// The build that made the results of `dirs`, as their [`CODE_FILE`]s name it; refuses folders
/// of different builds. None when no folder recorded one.
fn code_of(dirs: &[PathBuf]) -> Result<Option<String>> {
    let mut found: Option<(String, &PathBuf)> = None;
    for dir in dirs {
        let Ok(code) = std::fs::read_to_string(dir.join(CODE_FILE)) else { continue };
        match &found {
            Some((first, from)) if *first != code => bail!(
                "{} and {} were made by different builds ({} against {}); aggregate one build's results",
                from.display(),
                dir.display(),
                first.trim(),
                code.trim()
            ),
            Some(_) => {}
            None => found = Some((code, dir)),
        }
    }
    Ok(found.map(|(code, _)| code.trim().to_owned()))
}

/// A cell's key columns but its training seed, as summary.csv and trials.csv write them: method,
/// tactile, task, object, demos.
pub fn seedless_key(cell: &Cell) -> String {
    let Cell { method, task, object, demos, .. } = cell;
    format!("{method},{},{task},{object},{demos}", u8::from(cell.tactile))
}

/// A cell's key columns as summary.csv and trials.csv write them: [`seedless_key`], then the
/// training seed.
pub fn cell_key(cell: &Cell) -> String {
    format!("{},{}", seedless_key(cell), cell.training_seed)
}

/// A row of the sweep's `trials.csv`: the cell's columns, then the trial's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellTrial {
    pub method: Method,
    #[serde(with = "scenarios::zero_one")]
    pub tactile: bool,
    pub task: Task,
    pub object: Object,
    pub demos: usize,
    /// Which of the config's training seeds trained the policy (0 = the first).
    pub training_seed: u64,
    pub trial: u64,
    pub seed: u64,
    #[serde(with = "scenarios::zero_one")]
    pub success: bool,
    pub steps: usize,
    pub failure: Option<FailureReason>,
}

impl CellTrial {
    /// The cell that ran the trial.
    pub fn cell(&self) -> Cell {
        let Self { method, tactile, task, object, demos, training_seed, .. } = *self;
        Cell { method, tactile, task, object, demos, training_seed }
    }

    fn new(cell: &Cell, t: &Trial) -> Self {
        let Cell { method, tactile, task, object, demos, training_seed } = *cell;
        Self {
            method,
            tactile,
            task,
            object,
            demos,
            training_seed,
            trial: t.trial,
            seed: t.seed,
            success: t.success,
            steps: t.steps,
            failure: t.failure,
        }
    }
}

/// A row of `summary.csv`: one cell's successes with their 95% Wilson interval. `harness compare`
/// reads these back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SummaryRow {
    pub method: Method,
    #[serde(with = "scenarios::zero_one")]
    pub tactile: bool,
    pub task: Task,
    pub object: Object,
    pub demos: usize,
    /// Which of the config's training seeds trained the policy (0 = the first).
    pub training_seed: u64,
    pub successes: u32,
    pub trials: u32,
    #[serde(serialize_with = "scenarios::four_places")]
    pub rate: f64,
    #[serde(serialize_with = "scenarios::four_places")]
    pub wilson_low: f64,
    #[serde(serialize_with = "scenarios::four_places")]
    pub wilson_high: f64,
}

impl SummaryRow {
    pub fn new(cell: &Cell, tally: Tally) -> Self {
        let Cell { method, tactile, task, object, demos, training_seed } = *cell;
        let (wilson_low, wilson_high) = tally.wilson95();
        Self {
            method,
            tactile,
            task,
            object,
            demos,
            training_seed,
            successes: tally.successes,
            trials: tally.trials,
            rate: tally.rate(),
            wilson_low,
            wilson_high,
        }
    }

    /// The cell's key columns as they are written: method, tactile, task, object, demos, training
    /// seed.
    pub fn key(&self) -> String {
        let Self { method, tactile, task, object, demos, training_seed, .. } = *self;
        cell_key(&Cell { method, tactile, task, object, demos, training_seed })
    }

    pub fn tally(&self) -> Tally {
        Tally::new(self.successes, self.trials)
    }
}

/// Each cell's trials over all its training seeds, under the first seed's cell. With one seed
/// every cell is its own pool.
fn pool(cells: &BTreeMap<Cell, CellResult>) -> BTreeMap<Cell, CellResult> {
    let mut pooled: BTreeMap<Cell, CellResult> = BTreeMap::new();
    for (cell, result) in cells {
        let all = pooled.entry(cell.pooled()).or_insert_with(|| CellResult { cell: cell.pooled(), trials: Vec::new() });
        all.trials.extend(result.trials.iter().cloned());
    }
    pooled
}

/// The finished cells of `dirs`, which must come from one config.
pub fn read_cells(dirs: &[PathBuf]) -> Result<(SweepConfig, BTreeMap<Cell, CellResult>)> {
    let Some(first) = dirs.first() else { bail!("no result folders given") };
    let config_text = std::fs::read_to_string(first.join("config.toml"))
        .with_context(|| format!("{} is not a sweep folder (no config.toml)", first.display()))?;
    let mut cells = BTreeMap::new();
    for dir in dirs {
        let text = std::fs::read_to_string(dir.join("config.toml"))
            .with_context(|| format!("{} is not a sweep folder (no config.toml)", dir.display()))?;
        if text != config_text {
            bail!("{} was run with another config than {}", dir.display(), first.display());
        }
        let cells_dir = dir.join("cells");
        let Ok(entries) = std::fs::read_dir(&cells_dir) else { continue };
        for entry in entries {
            let path = entry?.path();
            if path.extension().is_none_or(|e| e != "json") {
                continue;
            }
            let result: CellResult = serde_json::from_slice(&std::fs::read(&path)?)
                .with_context(|| format!("{} is not a cell result", path.display()))?;
            if let Some(existing) = cells.get(&result.cell)
                && existing != &result
            {
                bail!("cell {} differs between result folders", result.cell.id());
            }
            cells.insert(result.cell.clone(), result);
        }
    }
    let config = SweepConfig::from_toml(&config_text, super::config::Preset::Quick)?;
    Ok((config, cells))
}

fn series_over_demos(cells: &BTreeMap<Cell, CellResult>, name: String, select: impl Fn(&Cell) -> bool) -> Series {
    let points = cells
        .iter()
        .filter(|(c, _)| select(c))
        .map(|(c, r)| {
            let t = r.tally();
            let (lo, hi) = t.wilson95();
            (c.demos as f64, t.rate(), lo, hi)
        })
        .collect();
    Series { name, points }
}

fn rate_text(t: Tally) -> String {
    format!("{:.1}%", 100.0 * t.rate())
}

/// The generalization table in the paper's layout, best rate per column in bold.
fn generalization_md(config: &SweepConfig, cells: &BTreeMap<Cell, CellResult>) -> String {
    let mut md = String::from("# Object generalization\n\n");
    let _ = writeln!(
        md,
        "Success rate of each method's policy trained on {} robot demos of the {}, evaluated on every object ({} trials a cell).\n",
        config.generalization_demos, config.objects[0], config.trials
    );
    let header: Vec<String> = config.objects.iter().map(|o| o.to_string()).collect();
    let _ = writeln!(md, "| Method | {} |", header.join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(header.len()));
    let lookup = |method: Method, object: Object| {
        let cell = Cell::new(method, false, Task::Grasp, object, config.generalization_demos);
        cells.get(&cell).map(CellResult::tally)
    };
    let best: Vec<Option<f64>> = config
        .objects
        .iter()
        .map(|&o| {
            // The oracle is a reference line, not a contender for the best rate.
            let contenders = config.methods.iter().filter(|m| !m.is_oracle());
            contenders.filter_map(|&m| lookup(m, o).map(|t| t.rate())).reduce(f64::max)
        })
        .collect();
    for &method in &config.methods {
        let row: Vec<String> = config
            .objects
            .iter()
            .zip(&best)
            .map(|(&o, best)| match lookup(method, o) {
                Some(t) if !method.is_oracle() && Some(t.rate()) == *best => {
                    format!("**{}** ({}/{})", rate_text(t), t.successes, t.trials)
                }
                Some(t) => format!("{} ({}/{})", rate_text(t), t.successes, t.trials),
                None => "missing".to_owned(),
            })
            .collect();
        let _ = writeln!(md, "| {} | {} |", method.label(), row.join(" | "));
    }
    md.push_str("\nThe paper's real-robot Table I (50 robot demos) for comparison:\n\n");
    let names: Vec<String> = PAPER_OBJECTS.iter().map(|o| o.to_string()).collect();
    let _ = writeln!(md, "| Method | {} |", names.join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(names.len()));
    for (method, rates) in PAPER_TABLE {
        let row: Vec<String> = rates.iter().map(|r| format!("{r:.1}%")).collect();
        let _ = writeln!(md, "| {method} | {} |", row.join(" | "));
    }
    md
}

fn copy_if_missing(from: &Path, to: &Path) -> Result<()> {
    if from != to && from.exists() && !to.exists() {
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent)?;
        }
        std::fs::copy(from, to).with_context(|| format!("copying {}", from.display()))?;
    }
    Ok(())
}

/// Writes the report of the cells in `dirs` into `out`.
pub fn write(dirs: &[PathBuf], out: &Path) -> Result<()> {
    let (config, cells) = read_cells(dirs)?;
    let code = code_of(dirs)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // The out folder names the build of the cells it reports, or none when they did not record one.
    match &code {
        Some(code) => scenarios::write_atomically(&out.join(CODE_FILE), format!("{code}\n").as_bytes())?,
        None => match std::fs::remove_file(out.join(CODE_FILE)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(e).with_context(|| format!("removing the stale {}", out.join(CODE_FILE).display()));
            }
            _ => {}
        },
    }
    let plan = Plan::new(&config);
    let missing: Vec<String> = plan.cells.iter().filter(|c| !cells.contains_key(c)).map(Cell::id).collect();

    let trials: Vec<CellTrial> =
        cells.iter().flat_map(|(cell, result)| result.trials.iter().map(move |t| CellTrial::new(cell, t))).collect();
    let summary: Vec<SummaryRow> = cells.iter().map(|(cell, result)| SummaryRow::new(cell, result.tally())).collect();
    scenarios::write_csv(&out.join("trials.csv"), &trials)?;
    scenarios::write_csv(&out.join("summary.csv"), &summary)?;
    // The figures, tables and claims read each cell pooled over its training seeds.
    let pooled = pool(&cells);

    let in_distribution = config.objects[0];
    let curve: Vec<Series> = config
        .methods
        .iter()
        .map(|&m| {
            series_over_demos(&pooled, m.label().to_owned(), |c| {
                c.method == m
                    && !c.tactile
                    && c.task == Task::Grasp
                    && c.object == in_distribution
                    && config.robot_demos.contains(&c.demos)
            })
        })
        .collect();
    write_figure(
        &out.join("success_vs_demos"),
        &[Panel { title: format!("Grasping the {in_distribution}"), x_label: "robot demos".into(), series: curve }],
    )?;
    let generalization = (config.generalization_demos > 0).then(|| generalization_md(&config, &pooled));
    if let Some(table) = &generalization {
        scenarios::write_atomically(&out.join("generalization.md"), table.as_bytes())?;
    }
    if config.tactile_ablation {
        let panels: Vec<Panel> = [(Task::Grasp, in_distribution), (Task::Peg, Object::Peg)]
            .into_iter()
            .map(|(task, object)| {
                let series = [(false, "no tactile"), (true, "human + robot tactile")]
                    .into_iter()
                    .map(|(tactile, name)| {
                        series_over_demos(&pooled, name.to_owned(), |c| {
                            c.method == Method::DpJif
                                && c.tactile == tactile
                                && c.task == task
                                && c.object == object
                                && config.ablation_demos_of(task).contains(&c.demos)
                        })
                    })
                    .collect();
                Panel { title: format!("DP + JIF, {task}"), x_label: "robot demos".into(), series }
            })
            .collect();
        write_figure(&out.join("tactile"), &panels)?;
    }

    let mut timings: Timings = BTreeMap::new();
    for dir in dirs {
        copy_if_missing(&dir.join("latents.png"), &out.join("latents.png"))?;
        copy_if_missing(&dir.join("latents.csv"), &out.join("latents.csv"))?;
        copy_if_missing(&dir.join("config.toml"), &out.join("config.toml"))?;
        for file in ["probe.json", "probe.md", "probe.png"] {
            copy_if_missing(&dir.join("probe").join(file), &out.join("probe").join(file))?;
        }
        for cell in cells.keys() {
            for trial in 0..config.gifs_per_cell {
                let gif = Path::new("gifs").join(cell.id()).join(format!("trial_{trial}.gif"));
                copy_if_missing(&dir.join(&gif), &out.join(&gif))?;
            }
        }
        let shard: Timings = std::fs::read(dir.join("timings.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .unwrap_or_default();
        for (stage, seconds) in shard {
            *timings.entry(stage).or_default() += seconds;
        }
    }
    // The claims pool each cell's seeds themselves and pair the trials of the same seed; then the
    // seeds side by side.
    let mut comparisons = super::claims::markdown(&super::claims::check(&config, &cells));
    comparisons.push_str(&super::claims::paired_md(&config, &cells));
    if config.training_seeds > 1 {
        comparisons.push_str(&seeds_md(&config, &cells));
    }
    let sections =
        Sections { build: code.as_deref(), comparisons, generalization: generalization.as_deref(), missing: &missing };
    let report = report_md(&config, &pooled, &sections, &timings, out);
    Ok(scenarios::write_atomically(&out.join("report.md"), report.as_bytes())?)
}

/// Each cell's training seeds side by side, beside their pool: how much of a cell's rate is the
/// seed's. A seed not yet evaluated reads "missing" in its own column.
fn seeds_md(config: &SweepConfig, cells: &BTreeMap<Cell, CellResult>) -> String {
    let mut by_seed: BTreeMap<Cell, BTreeMap<u64, Tally>> = BTreeMap::new();
    for (cell, result) in cells {
        by_seed.entry(cell.pooled()).or_default().insert(cell.training_seed, result.tally());
    }
    let mut md = String::from(
        "## Training seeds\n\nEach cell's encoder and policy trained with each seed on the same demos, \
         evaluated at the same states. The claims, figures and tables of this report pool a cell's \
         seeds: their intervals count the trials, not the spread between seeds, which the last \
         column shows.\n\n",
    );
    let columns = config.training_seeds;
    let heads: String = (0..columns).map(|i| format!(" seed {i} |")).collect();
    let _ = writeln!(
        md,
        "| cell |{heads} pooled | mean ± sd over seeds |\n|---|{}---|---|",
        "---|".repeat(columns as usize)
    );
    for (cell, seeds) in &by_seed {
        let rates: Vec<f64> = seeds.values().map(Tally::rate).collect();
        let mean = rates.iter().sum::<f64>() / rates.len() as f64;
        let spread = match rates.len() {
            1 => "-".to_owned(),
            n => {
                let var = rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
                format!("{:.1} ± {:.1}%", 100.0 * mean, 100.0 * var.sqrt())
            }
        };
        let each: String = (0..columns)
            .map(|i| seeds.get(&i).map_or(" missing |".to_owned(), |t| format!(" {}/{} |", t.successes, t.trials)))
            .collect();
        let touch = if cell.tactile { " + touch" } else { "" };
        let name = format!("{}{touch}, {} {}, {} demos", cell.method.label(), cell.task, cell.object, cell.demos);
        let t = seeds
            .values()
            .fold(Tally::new(0, 0), |all, t| Tally::new(all.successes + t.successes, all.trials + t.trials));
        let (lo, hi) = t.wilson95();
        let _ = writeln!(
            md,
            "| {name} |{each} {}/{} ({:.0}-{:.0}%) | {spread} |",
            t.successes,
            t.trials,
            100.0 * lo,
            100.0 * hi
        );
    }
    md.push('\n');
    md
}

/// What [`write`] gathers for `report.md` beyond the config and the cells.
struct Sections<'a> {
    /// The build that made the cells (its version and code fingerprint), which need not be the
    /// one writing the report; None when their folders did not record one.
    build: Option<&'a str>,
    /// The claims, the paired comparisons and, over several training seeds, the seeds table.
    comparisons: String,
    generalization: Option<&'a str>,
    missing: &'a [String],
}

fn report_md(
    config: &SweepConfig,
    cells: &BTreeMap<Cell, CellResult>,
    sections: &Sections,
    timings: &Timings,
    out: &Path,
) -> String {
    let Sections { build, comparisons, generalization, missing } = sections;
    let seeds = match config.training_seeds {
        1 => String::new(),
        n => format!(" for each of {n} training seeds, pooled below"),
    };
    let mut md = format!("# JIF bench sweep ({:?} preset)\n\n", config.preset);
    let build = match *build {
        Some(code) => match code.split_once(' ') {
            Some((version, fingerprint)) => format!("JIF bench {version} (code fingerprint {fingerprint}; "),
            None => format!("JIF bench ({code}; "),
        },
        None => format!("A build that did not record its code (no {CODE_FILE}; "),
    };
    let _ = writeln!(
        md,
        "{build}candle 0.11.1, MuJoCo 3.17.0). {} cells, {} trials each{seeds}; evaluation seeds are \
         `episode_seed({}, {}, object, trial)`, disjoint from demo and training seeds; every row of \
         trials.csv records its seed. {} artifacts or trials at a time, the cores shared among them \
         (CANDLE_NUM_THREADS={}, RAYON_NUM_THREADS={}).\n",
        cells.len(),
        config.trials,
        if config.validation_states { "validation" } else { "eval" },
        config.seed,
        config.threads,
        std::env::var("CANDLE_NUM_THREADS").unwrap_or_else(|_| "unset".into()),
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into())
    );
    let encoders = match config.encoder_training {
        EncoderTraining::Frozen => "frozen: their policies train on cached, standardised latents",
        EncoderTraining::FineTuned => "fine-tuned with their policies, at the DP baseline's budget",
    };
    let _ = writeln!(md, "Pre-trained encoders (JIF, TCL) are {encoders}.\n");
    if config.validation_states {
        md.push_str(
            "**Validation states** (`validation_states = true`): these rates are for choosing \
             hyperparameters, the same for every method; report the evaluation states' instead.\n\n",
        );
    }
    if !missing.is_empty() {
        let _ = writeln!(md, "**Missing cells** ({}): {}\n", missing.len(), missing.join(", "));
    }
    md.push_str(comparisons);
    md.push_str("## Success rate against robot demos\n\n![success vs demos](success_vs_demos.png)\n\n");
    md.push_str("| Method | demos | successes | rate | 95% Wilson interval |\n|---|---|---|---|---|\n");
    for (cell, result) in cells {
        if cell.tactile || cell.task != Task::Grasp || cell.object != config.objects[0] {
            continue;
        }
        let t = result.tally();
        let (lo, hi) = t.wilson95();
        let _ = writeln!(
            md,
            "| {} | {} | {}/{} | {:.1}% | {:.1}-{:.1}% |",
            cell.method.label(),
            cell.demos,
            t.successes,
            t.trials,
            100.0 * t.rate(),
            100.0 * lo,
            100.0 * hi
        );
    }
    md.push('\n');
    if let Some(table) = generalization {
        md.push_str(&table.replacen("# Object generalization", "## Object generalization", 1));
    }
    if config.tactile_ablation {
        md.push_str("\n## Tactile ablation\n\n![tactile](tactile.png)\n\n");
        md.push_str("| Task | touch | demos | successes | rate |\n|---|---|---|---|---|\n");
        for (cell, result) in cells
            .iter()
            .filter(|(c, _)| c.method == Method::DpJif && config.ablation_demos_of(c.task).contains(&c.demos))
        {
            if cell.task == Task::Grasp && cell.object != config.objects[0] {
                continue;
            }
            let t = result.tally();
            let touch = if cell.tactile { "human + robot" } else { "none" };
            let _ = writeln!(
                md,
                "| {} | {touch} | {} | {}/{} | {:.1}% |",
                cell.task,
                cell.demos,
                t.successes,
                t.trials,
                100.0 * t.rate()
            );
        }
    }
    if out.join("latents.png").exists() {
        md.push_str(
            "\n## Latent space\n\nJIF latents of two human demos per object, PCA to 2D.\n\n![latents](latents.png)\n",
        );
    }
    if let Ok(table) = std::fs::read_to_string(out.join("probe").join("probe.md")) {
        // The episode counts as the probe recorded them.
        let probe: serde_json::Value = std::fs::read(out.join("probe").join("probe.json"))
            .ok()
            .and_then(|bytes| serde_json::from_slice(&bytes).ok())
            .unwrap_or_default();
        let count = |side: &str| probe["episodes"][side].as_u64().unwrap_or(0);
        let (train, test) = (count("train"), count("test"));
        let _ = writeln!(
            md,
            "\n## Probe: what each representation keeps\n\nRidge linear probes on {} teleop demos of \
             the {} from validation-domain scenes, which no encoder or policy trained on: fitted on \
             {train} episodes and scored on the other {test}, spread over them (R^2; phase as \
             accuracy), with each feature set's spread: mean per-dimension std, |mean|/std (large \
             when every frame sits near one point) and effective rank (participation ratio). \
             Raw-pixel PCA and a randomly initialised encoder are references.\n\n{table}\n![probe](probe/probe.png)\n",
            train + test,
            config.objects[0],
        );
    }
    let failures: BTreeMap<&str, usize> = cells
        .values()
        .flat_map(|r| r.trials.iter().filter_map(|t| t.failure.map(FailureReason::name)))
        .fold(BTreeMap::new(), |mut m, f| {
            *m.entry(f).or_default() += 1;
            m
        });
    let _ = writeln!(md, "\n## Failures\n\n{failures:?} (rollout GIFs under gifs/<cell>/)\n");
    md.push_str("## Wall time per stage\n\n| stage | seconds |\n|---|---|\n");
    for (stage, seconds) in timings {
        let _ = writeln!(md, "| {stage} | {seconds:.0} |");
    }
    let _ = writeln!(md, "\n## Config\n\n```toml\n{}```", toml::to_string(config).unwrap_or_default());
    md
}
