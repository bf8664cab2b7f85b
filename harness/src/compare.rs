//! `harness compare BASE NEW`: a cell-by-cell regression check of two sweeps' summaries.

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

/// Cells of a summary.csv by their key columns (method, tactile, task, object, demos).
fn read_summary(path: &Path) -> Result<BTreeMap<String, Tally>> {
    let file = if path.is_dir() { path.join("summary.csv") } else { path.to_owned() };
    let text = std::fs::read_to_string(&file).with_context(|| format!("reading {}", file.display()))?;
    let mut lines = text.lines();
    if lines.next() != Some(crate::sweep::report::SUMMARY_HEADER) {
        bail!("{} is not a sweep summary (unexpected header)", file.display());
    }
    let mut cells = BTreeMap::new();
    for (n, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let parsed = (fields.len() == 10)
            .then(|| Some((fields[5].parse::<u32>().ok()?, fields[6].parse::<u32>().ok()?)))
            .flatten();
        let Some((successes, trials)) = parsed else {
            bail!("{} line {}: malformed row `{line}`", file.display(), n + 2);
        };
        cells.insert(fields[..5].join(","), Tally::new(successes, trials));
    }
    Ok(cells)
}

pub fn run(args: CompareArgs) -> Result<()> {
    if !(args.alpha > 0.0 && args.alpha < 1.0) {
        bail!("--alpha {} must be in (0, 1)", args.alpha);
    }
    let base = read_summary(&args.base)?;
    let new = read_summary(&args.new)?;
    println!("{:<48} {:>9} {:>9} {:>8}  verdict", "cell (method,tactile,task,object,demos)", "base", "new", "p(drop)");
    let mut failures = Vec::new();
    for (key, b) in &base {
        let Some(n) = new.get(key) else {
            println!("{key:<48} {:>9} {:>9} {:>8}  MISSING", format!("{}/{}", b.successes, b.trials), "-", "-");
            failures.push(format!("{key} is missing"));
            continue;
        };
        let p = drop_p_value(*b, *n);
        let verdict = if p < args.alpha { "DROP" } else { "ok" };
        println!(
            "{key:<48} {:>9} {:>9} {p:>8.4}  {verdict}",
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
        println!("{key:<48} {:>9} {:>9} {:>8}  new cell", "-", "", "");
    }
    if !failures.is_empty() {
        bail!("{} regression(s) at alpha {}: {}", failures.len(), args.alpha, failures.join("; "));
    }
    println!("no cell regressed at alpha {}", args.alpha);
    Ok(())
}
