//! `harness compare BASE NEW`: a cell-by-cell regression check of two sweeps' summaries.

use crate::sweep::report::SummaryRow;
use anyhow::{Context, Result, bail};
use clap::Args;
use reports::{Tally, drop_p_value};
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

pub fn run(args: CompareArgs) -> Result<()> {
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
