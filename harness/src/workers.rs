//! Work spread over threads, each with a rayon pool of its own.
//!
//! The command itself runs on a worker of rayon's global pool (main.rs). A plain thread that
//! calls into that pool (candle's products, the learning kernels) waits until one of its workers
//! is free, so threads beside the command would share the pool's other workers, or, with
//! `RAYON_NUM_THREADS=1`, wait forever. A pool per thread, with its share of the cores, serves
//! each at once.

use anyhow::Result;

/// Runs `work(i)` for every `i` in `0..threads`, each on a thread of its own inside a rayon pool
/// of its own, and returns the results in order (the first error, if any).
pub fn on_own_pools<R: Send>(threads: usize, work: impl Fn(usize) -> Result<R> + Sync) -> Result<Vec<R>> {
    let threads = threads.max(1);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let per_thread = (cores / threads).max(1);
    let work = &work;
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|i| {
                scope.spawn(move || -> Result<R> {
                    let pool = rayon::ThreadPoolBuilder::new().num_threads(per_thread).build()?;
                    pool.install(|| work(i))
                })
            })
            .collect();
        // Every thread is joined before the first error is returned.
        let results: Vec<Result<R>> = handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a worker thread panicked"))))
            .collect();
        results.into_iter().collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rayon::prelude::*;

    #[test]
    fn every_thread_is_served_even_from_a_one_thread_pool() -> Result<()> {
        // Called from the only worker of a pool, as the command is: every thread's rayon work is
        // done and comes back in order (tests/threads.rs runs the binary's own case).
        let outer = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
        let sums = outer
            .install(|| on_own_pools(3, |i| Ok((0..1000u64).into_par_iter().map(|x| x * i as u64).sum::<u64>())))?;
        assert_eq!(sums, [0, 499_500, 999_000]);
        let failed = on_own_pools(2, |i| if i == 1 { anyhow::bail!("worker {i} failed") } else { Ok(i) });
        assert_eq!(failed.expect_err("an error comes back").to_string(), "worker 1 failed");
        Ok(())
    }
}
