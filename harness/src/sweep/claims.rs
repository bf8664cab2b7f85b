//! The paper's claims, checked against a sweep's cells: what a reader of the report wants to know
//! first, with the figures each verdict rests on. Two rates count as separated only when their 95%
//! Wilson intervals do not overlap; beside them, the exact McNemar test of the trials the two
//! cells ran from the same starting states.

use super::CellResult;
use super::config::{Method, SweepConfig};
use super::grid::Cell;
use reports::{Discordant, Tally};
use scenarios::{Object, Task};
use std::collections::BTreeMap;
use std::fmt;
use std::fmt::Write as _;

/// The paper's few-demo regime: its claim is about this many robot demos or fewer.
pub const FEW_DEMOS: usize = 10;

/// How a claim fares in one sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The figures show it, separated where a comparison is asked for.
    Holds,
    /// The figures lean its way but the intervals overlap: more trials would tell.
    NotSeparated,
    /// The figures show the opposite, or not what it says.
    DoesNotHold,
}

impl fmt::Display for Verdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Verdict::Holds => "holds",
            Verdict::NotSeparated => "not separated",
            Verdict::DoesNotHold => "does not hold",
        })
    }
}

/// One claim of the paper, its verdict and the figures behind it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Claim {
    pub statement: &'static str,
    pub verdict: Verdict,
    pub evidence: String,
}

/// A cell's outcomes over its training seeds, keyed by training seed, trial and episode seed: two
/// cells' trials pair where their keys match, the same starting state under the same seed.
pub(crate) type Outcomes = BTreeMap<(u64, u64, u64), bool>;

/// The outcomes of `cell` (a pooled cell, seed 0's key) over every training seed; None when no
/// seed of it has run.
fn outcomes(cells: &BTreeMap<Cell, CellResult>, cell: &Cell) -> Option<Outcomes> {
    let found: Outcomes = cells
        .iter()
        .filter(|(c, _)| c.pooled() == *cell)
        .flat_map(|(c, r)| r.trials.iter().map(move |t| ((c.training_seed, t.trial, t.seed), t.success)))
        .collect();
    (!found.is_empty()).then_some(found)
}

fn tally_of(outcomes: &Outcomes) -> Tally {
    Tally::new(outcomes.values().filter(|&&s| s).count() as u32, outcomes.len() as u32)
}

/// A cell's successes over all its training seeds.
fn pooled(cells: &BTreeMap<Cell, CellResult>, cell: &Cell) -> Option<Tally> {
    outcomes(cells, cell).as_ref().map(tally_of)
}

/// Two cells side by side: each pooled over its seeds, and their trials at shared states paired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Comparison {
    pub first: Tally,
    pub second: Tally,
    /// Trials the two ran from the same starting state under the same training seed.
    pub shared: u32,
    pub paired: Discordant,
}

impl Comparison {
    fn of(cells: &BTreeMap<Cell, CellResult>, first: &Cell, second: &Cell) -> Option<Self> {
        Some(Self::of_outcomes(&outcomes(cells, first)?, &outcomes(cells, second)?))
    }

    /// Two sets of outcomes, each tallied whole and paired where their keys match: two cells of
    /// one sweep, or one cell of two sweeps.
    pub(crate) fn of_outcomes(a: &Outcomes, b: &Outcomes) -> Self {
        let shared: Vec<(bool, bool)> = a.iter().filter_map(|(key, &x)| Some((x, *b.get(key)?))).collect();
        Self { first: tally_of(a), second: tally_of(b), shared: shared.len() as u32, paired: Discordant::count(shared) }
    }

    /// "at the same N states A against B, p = P", or that no trials share a state.
    fn paired_text(&self) -> String {
        if self.shared == 0 {
            return "no trials at shared states".to_owned();
        }
        let Discordant { first_only, second_only } = self.paired;
        format!("at the same {} states {first_only} against {second_only}, p {}", self.shared, p_text(self.paired))
    }
}

fn p_text(paired: Discordant) -> String {
    match paired.p_value() {
        p if p < 0.001 => "< 0.001".to_owned(),
        p => format!("= {p:.3}"),
    }
}

fn interval(t: Tally) -> String {
    let (lo, hi) = t.wilson95();
    format!("{}/{} ({:.0}-{:.0}%)", t.successes, t.trials, 100.0 * lo, 100.0 * hi)
}

/// Whether `a`'s interval lies wholly above `b`'s.
fn separated_above(a: Tally, b: Tally) -> bool {
    a.wilson95().0 > b.wilson95().1
}

/// The verdict that the first cell beats the second at one of the demo counts of `pairs`, where
/// `leans` says whether a count's rates lean that way (the claim holds where they also separate),
/// and every count's figures under the two `names`.
fn paired(pairs: &[(usize, Comparison)], leans: impl Fn(Tally, Tally) -> bool, names: [&str; 2]) -> (Verdict, String) {
    let holds = |c: &Comparison| leans(c.first, c.second);
    let verdict = if pairs.iter().any(|(_, c)| holds(c) && separated_above(c.first, c.second)) {
        Verdict::Holds
    } else if pairs.iter().any(|(_, c)| holds(c)) {
        Verdict::NotSeparated
    } else {
        Verdict::DoesNotHold
    };
    let [first, second] = names;
    let evidence = pairs
        .iter()
        .map(|(d, c)| {
            format!(
                "{d} demos: {first} {} against {second} {}; {}",
                interval(c.first),
                interval(c.second),
                c.paired_text()
            )
        })
        .collect::<Vec<_>>()
        .join(". ");
    (verdict, evidence)
}

fn grasp(method: Method, object: Object, demos: usize) -> Cell {
    Cell::new(method, false, Task::Grasp, object, demos)
}

fn peg(tactile: bool, demos: usize) -> Cell {
    Cell::new(Method::DpJif, tactile, Task::Peg, Object::Peg, demos)
}

/// Every claim the sweep's cells (each training seed its own cell) can speak to, in the paper's
/// order.
pub fn check(config: &SweepConfig, cells: &BTreeMap<Cell, CellResult>) -> Vec<Claim> {
    let in_distribution = config.objects[0];
    let has = |m| config.methods.contains(&m);
    let mut claims = Vec::new();

    if has(Method::DpJif) && has(Method::Dp) {
        let pairs: Vec<(usize, Comparison)> = config
            .robot_demos
            .iter()
            .filter(|&&d| d <= FEW_DEMOS)
            .filter_map(|&d| {
                let jif = grasp(Method::DpJif, in_distribution, d);
                Some((d, Comparison::of(cells, &jif, &grasp(Method::Dp, in_distribution, d))?))
            })
            .collect();
        if !pairs.is_empty() {
            let twice = |jif: Tally, dp: Tally| jif.successes > 0 && jif.rate() > 2.0 * dp.rate();
            let (verdict, evidence) = paired(&pairs, twice, ["DP + JIF", "DP"]);
            claims.push(Claim {
                statement: "With 10 robot demos or fewer, DP + JIF succeeds more than twice as often as DP",
                verdict,
                evidence,
            });
        }
    }

    if has(Method::DpJif) && has(Method::DpTcl) && has(Method::Dp) {
        let demos = config.generalization_demos;
        let rows: Vec<(Object, [Tally; 3])> = config
            .objects
            .iter()
            .filter_map(|&o| {
                let of = |m| pooled(cells, &grasp(m, o, demos));
                Some((o, [of(Method::DpJif)?, of(Method::DpTcl)?, of(Method::Dp)?]))
            })
            .collect();
        if !rows.is_empty() {
            let ordered: Vec<Object> = rows
                .iter()
                .filter(|(_, [jif, tcl, dp])| jif.rate() >= tcl.rate() && tcl.rate() >= dp.rate())
                .map(|(o, _)| *o)
                .collect();
            let names = |list: &[Object]| list.iter().map(Object::to_string).collect::<Vec<_>>().join(", ");
            claims.push(Claim {
                statement: "Across objects, DP + JIF >= DP + TCL >= DP (by rate, the paper's Table I)",
                verdict: if 2 * ordered.len() > rows.len() { Verdict::Holds } else { Verdict::DoesNotHold },
                evidence: format!(
                    "on {} of {} objects at {demos} demos{}",
                    ordered.len(),
                    rows.len(),
                    if ordered.is_empty() { String::new() } else { format!(" ({})", names(&ordered)) }
                ),
            });
        }
    }

    if config.tactile_ablation {
        let pairs: Vec<(usize, Comparison)> = config
            .ablation_demos_of(Task::Peg)
            .iter()
            .filter_map(|&d| Some((d, Comparison::of(cells, &peg(true, d), &peg(false, d))?)))
            .collect();
        if !pairs.is_empty() {
            let above = |touch: Tally, none: Tally| touch.rate() > none.rate();
            let (verdict, evidence) = paired(&pairs, above, ["with touch", "without"]);
            claims.push(Claim { statement: "Touch helps DP + JIF on peg-in-hole", verdict, evidence });
        }
    }

    // With one demo count there is no curve to rise.
    if config.robot_demos.len() < 2 {
        return claims;
    }
    let falls: Vec<String> = config
        .methods
        .iter()
        .flat_map(|&m| {
            let mut counts = config.robot_demos.clone();
            counts.sort_unstable();
            let curve: Vec<(usize, Tally)> =
                counts.iter().filter_map(|&d| Some((d, pooled(cells, &grasp(m, in_distribution, d))?))).collect();
            curve
                .windows(2)
                .filter(|w| w[1].1.rate() < w[0].1.rate())
                .map(|w| {
                    let ((from, a), (to, b)) = (w[0], w[1]);
                    format!(
                        "{} falls from {}/{} at {from} demos to {}/{} at {to}",
                        m.label(),
                        a.successes,
                        a.trials,
                        b.successes,
                        b.trials
                    )
                })
                .collect::<Vec<_>>()
        })
        .collect();
    claims.push(Claim {
        statement: "Every method succeeds more often with more robot demos",
        verdict: if falls.is_empty() { Verdict::Holds } else { Verdict::DoesNotHold },
        evidence: if falls.is_empty() {
            "no method's rate falls as the demos grow".to_owned()
        } else {
            falls.join("; ")
        },
    });
    claims
}

/// The claims as the report's section.
pub fn markdown(claims: &[Claim]) -> String {
    let mut md = String::from(
        "## The paper's claims, checked\n\nSeparated means the 95% Wilson intervals do not overlap; \
         \"not separated\" means the rates lean the claim's way but more trials would be needed \
         to tell (`trials` in the config). Beside each comparison, the exact McNemar test of the \
         trials the two cells ran from the same starting states (two-sided p; the section below \
         has every pair).\n\n| claim | verdict | figures |\n|---|---|---|\n",
    );
    for claim in claims {
        md.push_str(&format!("| {} | **{}** | {} |\n", claim.statement, claim.verdict, claim.evidence));
    }
    md.push('\n');
    md
}

/// The report's paired comparisons: at each demo count of the curve, each pre-trained encoder
/// against DP and against the other, then touch against none in the ablation; each pair of cells
/// compared on the trials they ran from the same starting states.
pub fn paired_md(config: &SweepConfig, cells: &BTreeMap<Cell, CellResult>) -> String {
    let in_distribution = config.objects[0];
    let mut rows: Vec<(usize, String, Comparison)> = Vec::new();
    let mut counts = config.robot_demos.clone();
    counts.sort_unstable();
    let versus = [(Method::DpJif, Method::Dp), (Method::DpTcl, Method::Dp), (Method::DpJif, Method::DpTcl)];
    for &d in &counts {
        for (a, b) in versus.into_iter().filter(|(a, b)| config.methods.contains(a) && config.methods.contains(b)) {
            if let Some(c) = Comparison::of(cells, &grasp(a, in_distribution, d), &grasp(b, in_distribution, d)) {
                rows.push((d, format!("{} against {}", a.label(), b.label()), c));
            }
        }
    }
    if config.tactile_ablation {
        for (task, object) in [(Task::Grasp, in_distribution), (Task::Peg, Object::Peg)] {
            for &d in config.ablation_demos_of(task) {
                let touch = |tactile| Cell::new(Method::DpJif, tactile, task, object, d);
                if let Some(c) = Comparison::of(cells, &touch(true), &touch(false)) {
                    rows.push((d, format!("DP + JIF with touch against without, {task}"), c));
                }
            }
        }
    }
    if rows.is_empty() {
        return String::new();
    }
    let mut md = String::from(
        "## Paired comparisons\n\nTrial i of every cell starts from the same state, so two cells \
         can be compared trial by trial: only the states where one succeeded and the other failed \
         tell them apart. p is the two-sided exact McNemar test of those (the binomial at one \
         half), one test per row. Over training seeds it pairs each seed's trials with the same \
         seed's, so it asks whether these trained policies differ; the seed-to-seed spread is the \
         training seeds section's.\n\n\
         | demos | comparison | rates | shared states | only the first | only the second | p |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for (d, name, c) in rows {
        let _ = writeln!(
            md,
            "| {d} | {name} | {} against {} | {} | {} | {} | {} |",
            interval(c.first),
            interval(c.second),
            c.shared,
            c.paired.first_only,
            c.paired.second_only,
            if c.shared == 0 { "-".to_owned() } else { p_text(c.paired).replace("= ", "") }
        );
    }
    md.push('\n');
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::Trial;
    use crate::sweep::config::Preset;

    fn verdict(claims: &[Claim], start: &str) -> Verdict {
        claims.iter().find(|c| c.statement.starts_with(start)).map(|c| c.verdict).expect(start)
    }

    /// 15 trials of `cell` at states 0-14, the first `successes` of them succeeding.
    fn result(cell: Cell, successes: u64) -> (Cell, CellResult) {
        let trials = (0..15)
            .map(|trial| Trial { trial, seed: 1000 + trial, success: trial < successes, steps: 40, failure: None })
            .collect();
        (cell.clone(), CellResult { cell, trials })
    }

    /// The quick preset's cells at 15 trials, every cell's first `successes` succeeding unless set
    /// otherwise.
    fn cells(config: &SweepConfig, successes: u64) -> BTreeMap<Cell, CellResult> {
        let mut cells = BTreeMap::new();
        for &method in &config.methods {
            for &demos in &config.robot_demos {
                cells.extend([result(grasp(method, Object::Eggplant, demos), successes)]);
            }
            for &object in &config.objects {
                cells.extend([result(grasp(method, object, config.generalization_demos), successes)]);
            }
        }
        for tactile in [false, true] {
            cells.extend([result(peg(tactile, 100), successes)]);
        }
        cells
    }

    #[test]
    fn few_demo_separation_needs_disjoint_intervals() {
        let config = SweepConfig::preset(Preset::Quick).expect("quick");
        let mut cells = cells(&config, 5);
        let few = "With 10";
        assert_eq!(verdict(&check(&config, &cells), few), Verdict::DoesNotHold, "equal rates");
        // 3/15 against 1/15: three times DP, but the intervals overlap.
        cells.extend([result(grasp(Method::DpJif, Object::Eggplant, 10), 3)]);
        cells.extend([result(grasp(Method::Dp, Object::Eggplant, 10), 1)]);
        assert_eq!(verdict(&check(&config, &cells), few), Verdict::NotSeparated);
        // 9/15 against 1/15 at 10 demos: separated. 50 demos are not in the few-demo regime.
        cells.extend([result(grasp(Method::DpJif, Object::Eggplant, 10), 9)]);
        let claims = check(&config, &cells);
        assert_eq!(verdict(&claims, few), Verdict::Holds);
        let evidence = &claims[0].evidence;
        assert!(evidence.contains("10 demos: DP + JIF 9/15") && !evidence.contains("50 demos"), "{evidence}");
        // States 1-8 succeeded for JIF alone, none for DP alone: p = 2 / 2^8.
        assert!(evidence.ends_with("at the same 15 states 8 against 0, p = 0.008"), "{evidence}");
    }

    #[test]
    fn the_object_order_touch_and_rising_curves_are_read_from_the_cells() {
        let config = SweepConfig::preset(Preset::Quick).expect("quick");
        let mut cells = cells(&config, 5);
        // Ties keep the order: every object counts.
        let claims = check(&config, &cells);
        assert_eq!(verdict(&claims, "Across objects"), Verdict::Holds);
        assert!(claims.iter().any(|c| c.evidence.starts_with("on 5 of 5 objects")), "{claims:?}");
        for object in [Object::Banana, Object::Lego, Object::Hammer] {
            cells.extend([result(grasp(Method::Dp, object, 50), 9)]);
        }
        let claims = check(&config, &cells);
        assert_eq!(verdict(&claims, "Across objects"), Verdict::DoesNotHold);
        assert!(claims.iter().any(|c| c.evidence == "on 2 of 5 objects at 50 demos (eggplant, screwdriver)"));
        // Touch: the same rate with and without does not hold; 12/15 against 2/15 holds.
        assert_eq!(verdict(&claims, "Touch"), Verdict::DoesNotHold);
        // The peg's cells at the grasp's ablation count are not the peg's ablation.
        cells.extend([result(peg(true, 20), 12), result(peg(false, 20), 2)]);
        assert_eq!(verdict(&check(&config, &cells), "Touch"), Verdict::DoesNotHold);
        cells.extend([result(peg(true, 100), 12), result(peg(false, 100), 2)]);
        assert_eq!(verdict(&check(&config, &cells), "Touch"), Verdict::Holds);
        // A fall anywhere along a curve is named.
        assert_eq!(verdict(&check(&config, &cells), "Every method"), Verdict::Holds);
        cells.extend([result(grasp(Method::DpTcl, Object::Eggplant, 20), 2)]);
        let claims = check(&config, &cells);
        assert_eq!(verdict(&claims, "Every method"), Verdict::DoesNotHold);
        // It rises again at 50 demos, which is no fall.
        assert_eq!(claims.last().expect("claims").evidence, "DP + TCL falls from 5/15 at 10 demos to 2/15 at 20");
        // One demo count is no curve: the claim is left out rather than said to hold.
        let single = SweepConfig { robot_demos: vec![10], ..config };
        assert!(check(&single, &cells).iter().all(|c| !c.statement.starts_with("Every method")));
    }

    fn trials(outcomes: &[bool], first_seed: u64) -> Vec<Trial> {
        (0..outcomes.len() as u64)
            .map(|trial| Trial {
                trial,
                seed: first_seed + trial,
                success: outcomes[trial as usize],
                steps: 40,
                failure: None,
            })
            .collect()
    }

    /// The quick preset's curve at 10 demos alone, without the ablation.
    fn ten_demos() -> SweepConfig {
        SweepConfig {
            robot_demos: vec![10],
            tactile_ablation: false,
            ..SweepConfig::preset(Preset::Quick).expect("quick")
        }
    }

    fn insert(cells: &mut BTreeMap<Cell, CellResult>, cell: Cell, outcomes: &[bool], first_seed: u64) {
        cells.insert(cell.clone(), CellResult { cell, trials: trials(outcomes, first_seed) });
    }

    #[test]
    fn trials_pair_at_the_same_state_under_the_same_training_seed() {
        let config = ten_demos();
        let jif = grasp(Method::DpJif, Object::Eggplant, 10);
        let dp = grasp(Method::Dp, Object::Eggplant, 10);
        let mut cells = BTreeMap::new();
        // Seed 0: JIF succeeds at states 0 and 1, DP at state 1: one discordant pair.
        insert(&mut cells, jif.clone(), &[true, true, false], 50);
        insert(&mut cells, dp.clone(), &[false, true, false], 50);
        // Seed 1: DP alone succeeds at state 2; JIF alone at state 0.
        let seed1 = |c: &Cell| Cell { training_seed: 1, ..c.clone() };
        insert(&mut cells, seed1(&jif), &[true, false, false], 50);
        insert(&mut cells, seed1(&dp), &[false, false, true], 50);
        let c = Comparison::of(&cells, &jif, &dp).expect("both cells");
        assert_eq!((c.first, c.second), (Tally::new(3, 6), Tally::new(2, 6)), "pooled over both seeds");
        assert_eq!((c.shared, c.paired), (6, Discordant { first_only: 2, second_only: 1 }));
        // Trials from other starting states do not pair.
        insert(&mut cells, dp.clone(), &[false, true, false], 90);
        let c = Comparison::of(&cells, &jif, &dp).expect("both cells");
        assert_eq!((c.shared, c.paired), (3, Discordant { first_only: 1, second_only: 1 }), "seed 1 alone pairs");
        assert!(c.paired_text().starts_with("at the same 3 states 1 against 1, p = 1.000"), "{}", c.paired_text());

        let md = paired_md(&config, &cells);
        assert!(md.starts_with("## Paired comparisons"), "{md}");
        assert!(
            md.contains("| 10 | DP + JIF against DP | 3/6 (19-81%) against 2/6 (10-70%) | 3 | 1 | 1 | 1.000 |"),
            "{md}"
        );
        // Only pairs with both cells are rows: there is no TCL here.
        assert!(!md.contains("DP + TCL"), "{md}");
        assert!(paired_md(&SweepConfig { methods: vec![Method::Dp], ..config }, &cells).is_empty());
    }

    #[test]
    fn a_shift_at_shared_states_is_significant_where_the_intervals_overlap() {
        let config = ten_demos();
        // 100 states: DP succeeds at 10 of them, JIF at those and 12 more. The Wilson intervals
        // overlap (15-31% against 6-17%), but no state went DP's way alone.
        let dp: Vec<bool> = (0..100).map(|i| i < 10).collect();
        let jif: Vec<bool> = (0..100).map(|i| i < 22).collect();
        let mut cells = BTreeMap::new();
        insert(&mut cells, grasp(Method::DpJif, Object::Eggplant, 10), &jif, 0);
        insert(&mut cells, grasp(Method::Dp, Object::Eggplant, 10), &dp, 0);
        let claims = check(&config, &cells);
        let few = claims.iter().find(|c| c.statement.starts_with("With 10")).expect("the few-demo claim");
        assert_eq!(few.verdict, Verdict::NotSeparated, "the verdict stays the intervals'");
        assert!(few.evidence.ends_with("at the same 100 states 12 against 0, p < 0.001"), "{}", few.evidence);
    }
}
