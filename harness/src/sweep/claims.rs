//! The paper's claims, checked against a sweep's cells: what a reader of the report wants to know
//! first, with the figures each verdict rests on. Two rates count as separated only when their 95%
//! Wilson intervals do not overlap.

use super::config::{Method, SweepConfig};
use super::grid::Cell;
use reports::Tally;
use scenarios::{Object, Task};
use std::collections::BTreeMap;
use std::fmt;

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

fn interval(t: Tally) -> String {
    let (lo, hi) = t.wilson95();
    format!("{}/{} ({:.0}-{:.0}%)", t.successes, t.trials, 100.0 * lo, 100.0 * hi)
}

/// Whether `a`'s interval lies wholly above `b`'s.
fn separated_above(a: Tally, b: Tally) -> bool {
    a.wilson95().0 > b.wilson95().1
}

/// The verdict that `a` beats `b` at one of the demo counts of `pairs`, where `leans` says whether
/// a count's rates lean that way (the claim holds where they also separate), and every count's
/// figures under the two `names`.
fn paired(
    pairs: &[(usize, Tally, Tally)],
    leans: impl Fn(Tally, Tally) -> bool,
    names: [&str; 2],
) -> (Verdict, String) {
    let verdict = if pairs.iter().any(|&(_, a, b)| leans(a, b) && separated_above(a, b)) {
        Verdict::Holds
    } else if pairs.iter().any(|&(_, a, b)| leans(a, b)) {
        Verdict::NotSeparated
    } else {
        Verdict::DoesNotHold
    };
    let [first, second] = names;
    let evidence = pairs
        .iter()
        .map(|&(d, a, b)| format!("{d} demos: {first} {} against {second} {}", interval(a), interval(b)))
        .collect::<Vec<_>>()
        .join("; ");
    (verdict, evidence)
}

/// Every claim the sweep's cells can speak to, in the paper's order.
pub fn check(config: &SweepConfig, cells: &BTreeMap<Cell, Tally>) -> Vec<Claim> {
    let grasp = |method, object, demos| Cell::new(method, false, Task::Grasp, object, demos);
    let in_distribution = config.objects[0];
    let has = |m| config.methods.contains(&m);
    let mut claims = Vec::new();

    if has(Method::DpJif) && has(Method::Dp) {
        let pairs: Vec<(usize, Tally, Tally)> = config
            .robot_demos
            .iter()
            .filter(|&&d| d <= FEW_DEMOS)
            .filter_map(|&d| {
                let jif = cells.get(&grasp(Method::DpJif, in_distribution, d))?;
                Some((d, *jif, *cells.get(&grasp(Method::Dp, in_distribution, d))?))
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
                let of = |m| cells.get(&grasp(m, o, demos)).copied();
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
        let peg = |tactile, demos| Cell::new(Method::DpJif, tactile, Task::Peg, Object::Peg, demos);
        let pairs: Vec<(usize, Tally, Tally)> = config
            .ablation_demos
            .iter()
            .filter_map(|&d| Some((d, *cells.get(&peg(true, d))?, *cells.get(&peg(false, d))?)))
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
                counts.iter().filter_map(|&d| Some((d, *cells.get(&grasp(m, in_distribution, d))?))).collect();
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
         to tell (`trials` in the config).\n\n| claim | verdict | figures |\n|---|---|---|\n",
    );
    for claim in claims {
        md.push_str(&format!("| {} | **{}** | {} |\n", claim.statement, claim.verdict, claim.evidence));
    }
    md.push('\n');
    md
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::config::Preset;

    fn grasp(method: Method, object: Object, demos: usize) -> Cell {
        Cell::new(method, false, Task::Grasp, object, demos)
    }

    fn verdict(claims: &[Claim], start: &str) -> Verdict {
        claims.iter().find(|c| c.statement.starts_with(start)).map(|c| c.verdict).expect(start)
    }

    /// The quick preset's cells at 15 trials, every rate `successes` unless set otherwise.
    fn cells(config: &SweepConfig, successes: u32) -> BTreeMap<Cell, Tally> {
        let mut cells = BTreeMap::new();
        for &method in &config.methods {
            for &demos in &config.robot_demos {
                cells.insert(grasp(method, Object::Eggplant, demos), Tally::new(successes, 15));
            }
            for &object in &config.objects {
                cells.insert(grasp(method, object, config.generalization_demos), Tally::new(successes, 15));
            }
        }
        for tactile in [false, true] {
            let cell = Cell::new(Method::DpJif, tactile, Task::Peg, Object::Peg, 20);
            cells.insert(cell, Tally::new(successes, 15));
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
        cells.insert(grasp(Method::DpJif, Object::Eggplant, 10), Tally::new(3, 15));
        cells.insert(grasp(Method::Dp, Object::Eggplant, 10), Tally::new(1, 15));
        assert_eq!(verdict(&check(&config, &cells), few), Verdict::NotSeparated);
        // 9/15 against 1/15 at 10 demos: separated. 50 demos are not in the few-demo regime.
        cells.insert(grasp(Method::DpJif, Object::Eggplant, 10), Tally::new(9, 15));
        let claims = check(&config, &cells);
        assert_eq!(verdict(&claims, few), Verdict::Holds);
        let evidence = &claims[0].evidence;
        assert!(evidence.contains("10 demos: DP + JIF 9/15") && !evidence.contains("50 demos"), "{evidence}");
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
            cells.insert(grasp(Method::Dp, object, 50), Tally::new(9, 15));
        }
        let claims = check(&config, &cells);
        assert_eq!(verdict(&claims, "Across objects"), Verdict::DoesNotHold);
        assert!(claims.iter().any(|c| c.evidence == "on 2 of 5 objects at 50 demos (eggplant, screwdriver)"));
        // Touch: the same rate with and without does not hold; 12/15 against 2/15 holds.
        assert_eq!(verdict(&claims, "Touch"), Verdict::DoesNotHold);
        let peg = |tactile| Cell::new(Method::DpJif, tactile, Task::Peg, Object::Peg, 20);
        cells.insert(peg(true), Tally::new(12, 15));
        cells.insert(peg(false), Tally::new(2, 15));
        assert_eq!(verdict(&check(&config, &cells), "Touch"), Verdict::Holds);
        // A fall anywhere along a curve is named.
        assert_eq!(verdict(&check(&config, &cells), "Every method"), Verdict::Holds);
        cells.insert(grasp(Method::DpTcl, Object::Eggplant, 20), Tally::new(2, 15));
        let claims = check(&config, &cells);
        assert_eq!(verdict(&claims, "Every method"), Verdict::DoesNotHold);
        // It rises again at 50 demos, which is no fall.
        assert_eq!(claims.last().expect("claims").evidence, "DP + TCL falls from 5/15 at 10 demos to 2/15 at 20");
        // One demo count is no curve: the claim is left out rather than said to hold.
        let single = SweepConfig { robot_demos: vec![10], ..config };
        assert!(check(&single, &cells).iter().all(|c| !c.statement.starts_with("Every method")));
    }
}
