//! Yield of the scripted demonstrators, physics only:
//! `cargo run --release -p sim --example demo_yield -- [EPISODES] [grasp|peg]`.
//! Prints, per style and object, successes, frames per episode, failure reasons and wall time.

use scenarios::*;
use sim::demo::record_demo;
use sim::{Env, SimConfig};
fn main() {
    let n: u64 = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(20);
    let task: Task = std::env::args().nth(2).map(|a| a.parse().expect("demo")).unwrap_or(Task::Grasp);
    let mut env = Env::new(SimConfig { render: false, ..SimConfig::default() }).expect("demo");
    for style in DemoStyle::ALL {
        for &object in task.objects() {
            let t = std::time::Instant::now();
            let mut ok = 0;
            let mut frames = 0;
            let mut fails = std::collections::BTreeMap::new();
            for seed in 0..n {
                let ep = record_demo(&mut env, task, object, *style, seed).expect("demo");
                if ep.outcome == Outcome::Success {
                    ok += 1;
                } else {
                    *fails.entry(format!("{:?}", ep.outcome)).or_insert(0) += 1;
                }
                frames += ep.frames.len();
            }
            println!(
                "{style} {object}: {ok}/{n} frames/ep {:.0} {:?} {:.2}s",
                frames as f64 / n as f64,
                fails,
                t.elapsed().as_secs_f64()
            );
        }
    }
}
