//! `harness compare BASE NEW`: a cell-by-cell regression check of two sweeps' summaries, or with
//! `--paired`, their trials paired state by state.

use crate::sweep::claims::{Comparison, Outcomes};
use crate::sweep::grid::Cell;
use crate::sweep::report::{CellTrial, SummaryRow, cell_key, seedless_key};
use anyhow::{Context, Result, bail};
use clap::Args;
use reports::{Tally, drop_p_value};
use std::collections::{BTreeMap, BTreeSet};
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

/// Each cell's outcomes over its training seeds (under its seed-0 key), from a sweep's trials.csv.
fn read_trials(path: &Path) -> Result<BTreeMap<Cell, Outcomes>> {
    let file = if path.is_dir() { path.join("trials.csv") } else { path.to_owned() };
    let rows: Vec<(u64, CellTrial)> =
        scenarios::read_csv(&file).with_context(|| format!("{} is not a sweep's trials", file.display()))?;
    let mut cells: BTreeMap<Cell, Outcomes> = BTreeMap::new();
    let mut states = BTreeSet::new();
    for (line, trial) in rows {
        let cell = trial.cell();
        if !states.insert((cell.clone(), trial.seed)) {
            bail!("{} line {line}: cell {} has the state seed {} twice", file.display(), cell_key(&cell), trial.seed);
        }
        let outcomes = cells.entry(cell.pooled()).or_default();
        outcomes.insert((cell.training_seed, trial.trial, trial.seed), trial.success);
    }
    if cells.is_empty() {
        bail!("{} holds no trials: nothing to pair", file.display());
    }
    Ok(cells)
}

/// The cells both sweeps ran, paired state by state: a row for each training seed both ran (labelled
/// with the cell's key), then one for each cell of several such seeds, pooled over them; and the
/// keys of the cells only one sweep ran.
fn paired(base: &BTreeMap<Cell, Outcomes>, new: &BTreeMap<Cell, Outcomes>) -> (Vec<(String, Comparison)>, Vec<String>) {
    let seeds_of = |o: &Outcomes| o.keys().map(|(seed, _, _)| *seed).collect::<BTreeSet<u64>>();
    let of_seeds = |o: &Outcomes, seeds: &BTreeSet<u64>| -> Outcomes {
        o.iter().filter(|((seed, _, _), _)| seeds.contains(seed)).map(|(k, v)| (*k, *v)).collect()
    };
    let (mut rows, mut pooled, mut alone) = (Vec::new(), Vec::new(), Vec::new());
    let empty = Outcomes::new();
    for cell in base.keys().chain(new.keys().filter(|c| !base.contains_key(*c))) {
        let (b, n) = (base.get(cell).unwrap_or(&empty), new.get(cell).unwrap_or(&empty));
        let (in_base, in_new) = (seeds_of(b), seeds_of(n));
        let key = |seed: u64| cell_key(&Cell { training_seed: seed, ..cell.clone() });
        alone.extend(in_base.symmetric_difference(&in_new).map(|&seed| key(seed)));
        let shared: BTreeSet<u64> = in_base.intersection(&in_new).copied().collect();
        for &seed in &shared {
            let one = BTreeSet::from([seed]);
            rows.push((key(seed), Comparison::of_outcomes(&of_seeds(b, &one), &of_seeds(n, &one))));
        }
        if shared.len() > 1 {
            let label = format!("{}, {} seeds", seedless_key(cell), shared.len());
            pooled.push((label, Comparison::of_outcomes(&of_seeds(b, &shared), &of_seeds(n, &shared))));
        }
    }
    rows.sort_by(|a, b| a.0.cmp(&b.0));
    pooled.sort_by(|a, b| a.0.cmp(&b.0));
    alone.sort();
    rows.extend(pooled);
    (rows, alone)
}

fn paired_line(label: &str, c: &Comparison) -> String {
    format!(
        "{label:<50} {:>9} {:>9} {:>10} {:>9}  {:.3}",
        format!("{}/{}", c.first.successes, c.first.trials),
        format!("{}/{}", c.second.successes, c.second.trials),
        c.paired.first_only,
        c.paired.second_only,
        c.paired.p_value()
    )
}

fn run_paired(args: &CompareArgs) -> Result<()> {
    let base = read_trials(&args.base)?;
    let new = read_trials(&args.new)?;
    let (rows, alone) = paired(&base, &new);
    if rows.is_empty() {
        bail!("{} and {} share no cell: nothing to pair", args.base.display(), args.new.display());
    }
    println!(
        "{:<50} {:>9} {:>9} {:>10} {:>9}  McNemar p",
        "cell (method,tactile,task,object,demos,seed)", "base", "new", "base only", "new only"
    );
    for (label, comparison) in &rows {
        println!("{}", paired_line(label, comparison));
    }
    for key in &alone {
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
    use reports::Discordant;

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
        // Trial i starts from state i, as in a sweep.
        for (cell, seed, success) in rows {
            let outcome = if *success { "1,60," } else { "0,120,timeout" };
            text.push_str(&format!("{cell},{seed},{seed},{outcome}\n"));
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
        let (rows, alone) = paired(&base, &new);
        let labels: Vec<&str> = rows.iter().map(|(label, _)| label.as_str()).collect();
        assert_eq!(labels, [jif, jif_seed1, "dp_jif,0,grasp,eggplant,10, 2 seeds"]);
        assert_eq!(alone, [tcl], "the TCL cell is in one sweep only");
        let seed0 = rows[0].1;
        assert_eq!((seed0.first, seed0.second), (Tally::new(3, 4), Tally::new(2, 3)));
        assert_eq!(seed0.paired, Discordant { first_only: 1, second_only: 1 }, "state 4 is not paired");
        assert_eq!(seed0.paired.p_value(), 1.0);
        let both = rows[2].1;
        assert_eq!((both.first, both.second), (Tally::new(4, 5), Tally::new(2, 4)));
        assert_eq!(both.paired, Discordant { first_only: 2, second_only: 1 });
        let line = paired_line("x", &both);
        assert!(line.ends_with("2         1  1.000"), "{line}");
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
