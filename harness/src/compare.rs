//! `harness compare BASE NEW`: a cell-by-cell regression check of two sweeps' summaries, or with
//! `--paired`, their trials paired state by state.

use crate::sweep::report::{CellTrial, SummaryRow};
use anyhow::{Context, Result, bail};
use clap::Args;
use reports::{Discordant, Tally, drop_p_value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct CompareArgs {
    /// The reference sweep: its folder or its summary.csv.
    base: PathBuf,
    /// The sweep to check against it.
    new: PathBuf,
    /// Significance level of the one-sided two-proportion test for a drop.
    #[arg(long, default_value_t = 0.05)]
    alpha: f64,
    /// Pair the two sweeps' trials.csv by cell and starting state instead, and give each cell's
    /// exact McNemar test (two-sided): for telling two configs apart on the same states. Checks
    /// nothing, so it never fails on the rates.
    #[arg(long)]
    paired: bool,
}

/// Cells of a summary.csv by their key columns (method, tactile, task, object, demos, training
/// seed).
fn read_summary(path: &Path) -> Result<BTreeMap<String, Tally>> {
    let file = if path.is_dir() { path.join("summary.csv") } else { path.to_owned() };
    let rows: Vec<(u64, SummaryRow)> =
        scenarios::read_csv(&file).with_context(|| format!("{} is not a sweep summary", file.display()))?;
    let mut cells = BTreeMap::new();
    let mut first_line = BTreeMap::new();
    for (line, row) in rows {
        let at = format!("{} line {line}", file.display());
        let key = row.key();
        if row.trials == 0 {
            bail!("{at}: cell {key} has no trials");
        }
        if row.successes > row.trials {
            bail!("{at}: cell {key} has {} successes in {} trials", row.successes, row.trials);
        }
        if let Some(first) = first_line.insert(key.clone(), line) {
            bail!("{at}: cell {key} appears again (first on line {first})");
        }
        cells.insert(key, row.tally());
    }
    if cells.is_empty() {
        bail!("{} holds no cells: nothing to compare", file.display());
    }
    Ok(cells)
}

/// Each cell's outcomes by the trial's starting seed, from a sweep's trials.csv.
fn read_trials(path: &Path) -> Result<BTreeMap<String, BTreeMap<u64, bool>>> {
    let file = if path.is_dir() { path.join("trials.csv") } else { path.to_owned() };
    let rows: Vec<(u64, CellTrial)> =
        scenarios::read_csv(&file).with_context(|| format!("{} is not a sweep's trials", file.display()))?;
    let mut cells: BTreeMap<String, BTreeMap<u64, bool>> = BTreeMap::new();
    for (line, trial) in rows {
        let key = trial.key();
        if cells.entry(key.clone()).or_default().insert(trial.seed, trial.success).is_some() {
            bail!("{} line {line}: cell {key} has the state seed {} twice", file.display(), trial.seed);
        }
    }
    if cells.is_empty() {
        bail!("{} holds no trials: nothing to pair", file.display());
    }
    Ok(cells)
}

/// One cell of two sweeps paired state by state.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PairedCell {
    base: Tally,
    new: Tally,
    /// Over the states both evaluated.
    discordant: Discordant,
}

impl PairedCell {
    fn of(base: &BTreeMap<u64, bool>, new: &BTreeMap<u64, bool>) -> Self {
        let tally = |t: &BTreeMap<u64, bool>| Tally::new(t.values().filter(|s| **s).count() as u32, t.len() as u32);
        let pairs = base.iter().filter_map(|(seed, first)| Some((*first, *new.get(seed)?)));
        Self { base: tally(base), new: tally(new), discordant: Discordant::count(pairs) }
    }

    /// Two cells' trials together, as one test: each policy still paired with its own peer.
    fn pool(self, other: Self) -> Self {
        let add = |a: Tally, b: Tally| Tally::new(a.successes + b.successes, a.trials + b.trials);
        Self {
            base: add(self.base, other.base),
            new: add(self.new, other.new),
            discordant: Discordant {
                first_only: self.discordant.first_only + other.discordant.first_only,
                second_only: self.discordant.second_only + other.discordant.second_only,
            },
        }
    }

    fn line(&self, label: &str) -> String {
        let Self { base, new, discordant } = self;
        format!(
            "{label:<50} {:>9} {:>9} {:>10} {:>9}  {:.3}",
            format!("{}/{}", base.successes, base.trials),
            format!("{}/{}", new.successes, new.trials),
            discordant.first_only,
            discordant.second_only,
            discordant.p_value()
        )
    }
}

/// The cells both sweeps ran, by key, then each cell pooled over its training seeds where it has
/// several (the key without its last column, the seed).
fn paired(
    base: &BTreeMap<String, BTreeMap<u64, bool>>,
    new: &BTreeMap<String, BTreeMap<u64, bool>>,
) -> (BTreeMap<String, PairedCell>, BTreeMap<String, (usize, PairedCell)>) {
    let cells: BTreeMap<String, PairedCell> =
        base.iter().filter_map(|(key, b)| Some((key.clone(), PairedCell::of(b, new.get(key)?)))).collect();
    let mut pooled: BTreeMap<String, (usize, PairedCell)> = BTreeMap::new();
    for (key, cell) in &cells {
        let cell_key = key.rsplit_once(',').map_or(key.as_str(), |(cell_key, _seed)| cell_key);
        match pooled.get_mut(cell_key) {
            Some((seeds, sum)) => {
                *seeds += 1;
                *sum = sum.pool(*cell);
            }
            None => {
                pooled.insert(cell_key.to_owned(), (1, *cell));
            }
        }
    }
    pooled.retain(|_, (seeds, _)| *seeds > 1);
    (cells, pooled)
}

fn run_paired(args: &CompareArgs) -> Result<()> {
    let base = read_trials(&args.base)?;
    let new = read_trials(&args.new)?;
    let (cells, pooled) = paired(&base, &new);
    if cells.is_empty() {
        bail!("{} and {} share no cell: nothing to pair", args.base.display(), args.new.display());
    }
    println!(
        "{:<50} {:>9} {:>9} {:>10} {:>9}  McNemar p",
        "cell (method,tactile,task,object,demos,seed)", "base", "new", "base only", "new only"
    );
    for (key, cell) in &cells {
        println!("{}", cell.line(key));
    }
    for (key, (seeds, cell)) in &pooled {
        println!("{}", cell.line(&format!("{key}, {seeds} seeds")));
    }
    for key in base.keys().filter(|k| !new.contains_key(*k)).chain(new.keys().filter(|k| !base.contains_key(*k))) {
        println!("{key:<50} in one sweep only");
    }
    Ok(())
}

pub fn run(args: CompareArgs) -> Result<()> {
    if args.paired {
        return run_paired(&args);
    }
    if !(args.alpha > 0.0 && args.alpha < 1.0) {
        bail!("--alpha {} must be in (0, 1)", args.alpha);
    }
    let base = read_summary(&args.base)?;
    let new = read_summary(&args.new)?;
    println!(
        "{:<50} {:>9} {:>9} {:>8}  verdict",
        "cell (method,tactile,task,object,demos,seed)", "base", "new", "p(drop)"
    );
    let mut failures = Vec::new();
    for (key, b) in &base {
        let Some(n) = new.get(key) else {
            println!("{key:<50} {:>9} {:>9} {:>8}  MISSING", format!("{}/{}", b.successes, b.trials), "-", "-");
            failures.push(format!("{key} is missing"));
            continue;
        };
        let p = drop_p_value(*b, *n);
        let verdict = if p < args.alpha { "DROP" } else { "ok" };
        println!(
            "{key:<50} {:>9} {:>9} {p:>8.4}  {verdict}",
            format!("{}/{}", b.successes, b.trials),
            format!("{}/{}", n.successes, n.trials)
        );
        if p < args.alpha {
            failures.push(format!(
                "{key} dropped from {}/{} to {}/{} (p = {p:.4})",
                b.successes, b.trials, n.successes, n.trials
            ));
        }
    }
    for key in new.keys().filter(|k| !base.contains_key(*k)) {
        println!("{key:<50} {:>9} {:>9} {:>8}  new cell", "-", "", "");
    }
    if !failures.is_empty() {
        bail!("{} regression(s) at alpha {}: {}", failures.len(), args.alpha, failures.join("; "));
    }
    println!("no cell regressed at alpha {}", args.alpha);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(rows: &[&str]) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("summary.csv");
        let header = scenarios::header::<SummaryRow>().expect("a row type").join(",");
        let mut text = format!("{header}\n");
        for row in rows {
            text.push_str(row);
            text.push('\n');
        }
        std::fs::write(&path, text).expect("write");
        (dir, path)
    }

    fn trials(rows: &[(&str, u64, bool)]) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("trials.csv");
        let header = scenarios::header::<CellTrial>().expect("a row type").join(",");
        let mut text = format!("{header}\n");
        for (i, (cell, seed, success)) in rows.iter().enumerate() {
            let outcome = if *success { "1,60," } else { "0,120,timeout" };
            text.push_str(&format!("{cell},{i},{seed},{outcome}\n"));
        }
        std::fs::write(&path, text).expect("write");
        (dir, path)
    }

    #[test]
    fn paired_trials_count_the_states_where_the_sweeps_differ() {
        let (jif, jif_seed1, tcl) =
            ("dp_jif,0,grasp,eggplant,10,0", "dp_jif,0,grasp,eggplant,10,1", "dp_tcl,0,grasp,eggplant,10,0");
        // Seed 0: the base succeeds at states 1, 2 and 4, the new sweep at 2 and 3; only the base
        // ran state 4.
        let (_b, base) = trials(&[
            (jif, 1, true),
            (jif, 2, true),
            (jif, 3, false),
            (jif, 4, true),
            (jif_seed1, 1, true),
            (tcl, 1, true),
        ]);
        let (_n, new) = trials(&[(jif, 3, true), (jif, 2, true), (jif, 1, false), (jif_seed1, 1, false)]);
        let (base, new) = (read_trials(&base).expect("base"), read_trials(&new).expect("new"));
        let (cells, pooled) = paired(&base, &new);
        assert_eq!(cells.keys().collect::<Vec<_>>(), [jif, jif_seed1], "the TCL cell is in one sweep only");
        let seed0 = cells[jif];
        assert_eq!((seed0.base, seed0.new), (Tally::new(3, 4), Tally::new(2, 3)));
        assert_eq!(seed0.discordant, Discordant { first_only: 1, second_only: 1 }, "state 4 is not paired");
        assert_eq!(seed0.discordant.p_value(), 1.0);
        let (seeds, both) = pooled["dp_jif,0,grasp,eggplant,10"];
        assert_eq!(seeds, 2);
        assert_eq!((both.base, both.new), (Tally::new(4, 5), Tally::new(2, 4)));
        assert_eq!(both.discordant, Discordant { first_only: 2, second_only: 1 });
        assert!(both.line("x").ends_with("2         1  1.000"), "{}", both.line("x"));
        // A state twice in one cell, or a file of something else, is refused by name.
        let (_d, twice) = trials(&[(jif, 1, true), (jif, 1, false)]);
        let err = read_trials(&twice).expect_err("refused").to_string();
        assert!(err.contains("line 3: cell dp_jif,0,grasp,eggplant,10,0 has the state seed 1 twice"), "{err}");
        let (_s, summary_path) = summary(&["dp,0,grasp,eggplant,50,0,1,2,0.5,0.1,0.9"]);
        let err = format!("{:#}", read_trials(&summary_path).expect_err("a summary"));
        assert!(err.contains("is not a sweep's trials"), "{err}");
    }

    #[test]
    fn summaries_that_cannot_be_compared_are_refused_by_line() {
        let err = |rows: &[&str]| {
            let (_dir, path) = summary(rows);
            read_summary(&path).expect_err("refused").to_string()
        };
        let row = |s: u32, t: u32| format!("dp,0,grasp,eggplant,50,0,{s},{t},0.5,0.1,0.9");
        assert!(err(&[]).contains("holds no cells"));
        assert!(err(&[&row(0, 0)]).contains("line 2: cell dp,0,grasp,eggplant,50,0 has no trials"));
        assert!(err(&[&row(16, 15)]).contains("has 16 successes in 15 trials"));
        assert!(
            err(&[&row(15, 15), &row(0, 15)])
                .contains("line 3: cell dp,0,grasp,eggplant,50,0 appears again (first on line 2)")
        );
        let malformed = format!("{:#}", {
            let (_dir, path) = summary(&["dp,0,grasp"]);
            read_summary(&path).expect_err("refused")
        });
        assert!(malformed.contains("is not a sweep summary") && malformed.contains("line 2: 3 fields"), "{malformed}");
        let (_dir, path) = summary(&[]);
        std::fs::write(&path, "step,loss\n1,0.5\n").expect("write");
        let other = format!("{:#}", read_summary(&path).expect_err("another file"));
        assert!(other.contains("is not a sweep summary") && other.contains("the header is `step,loss`"), "{other}");
        // Counts at the limit of the format still compare, without overflow.
        let (_dir, path) = summary(&[&row(u32::MAX, u32::MAX)]);
        let cells = read_summary(&path).expect("largest counts");
        let tally = cells.values().next().copied().expect("a cell");
        assert_eq!(drop_p_value(tally, tally), 1.0);
    }
}
