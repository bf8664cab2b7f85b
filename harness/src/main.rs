//! `harness`: the JIF bench command line.

/// mimalloc keeps freed pages for reuse; glibc's malloc hands the large buffers of each training
/// step back to the kernel and faults them in again.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let missing = missing_thread_settings();
    if args.len() > 1 && !missing.is_empty() {
        restart_with(&args, &missing);
    }
    policies::tune_matrix_products();
    // The command runs on one of rayon's threads: candle's gemm and the learning kernels split
    // large ops over rayon's pool, and from outside the pool every split is a hand-off to a worker
    // and a wake-up back, where a worker runs its own share (faster: docs/benchmarks.md).
    match rayon::scope(|_| harness::run(args)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            // Help and version requests come back from clap as errors that print themselves.
            if let Some(clap_error) = error.downcast_ref::<clap::Error>() {
                clap_error.exit();
            }
            eprintln!("error: {error}");
            for cause in error.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}

/// candle's variable for the size of its own thread pool.
const CANDLE_THREADS: &str = "CANDLE_NUM_THREADS";

/// rayon's variable for the size of its pool, which candle also reads.
const RAYON_THREADS: &str = "RAYON_NUM_THREADS";

/// The thread settings this process lacks, with the values it runs under:
/// - One candle thread. candle runs large elementwise ops on a global pool of its own, with one
///   spinning thread per extra core and one caller served at a time, beside rayon's pool where
///   gemm and the learning kernels already split their work. A sweep runs one artifact per core,
///   so its workers would queue on that pool while its thread takes their cores (two policies
///   side by side trained at half the speed of one alone); a JIF step on two threads runs its two
///   encoders side by side and is faster without it (docs/benchmarks.md).
/// - rayon's thread count, spelled out as rayon would choose it. candle reads the variable before
///   every matrix product and, where it is unset, counts the physical cores in /proc/cpuinfo
///   each time, tens of microseconds a product (docs/benchmarks.md).
///
/// Both are read when first needed, and the environment of a running process cannot be changed
/// safely, hence the restart.
fn missing_thread_settings() -> Vec<(&'static str, String)> {
    let mut missing = Vec::new();
    if std::env::var_os(CANDLE_THREADS).is_none() {
        missing.push((CANDLE_THREADS, "1".to_string()));
    }
    if std::env::var_os(RAYON_THREADS).is_none() {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        missing.push((RAYON_THREADS, threads.to_string()));
    }
    missing
}

/// Starts this command again with `settings` in its environment, in place of this process (same
/// pid, same terminal).
fn restart_with(args: &[std::ffi::OsString], settings: &[(&str, String)]) {
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        let Ok(program) = std::env::current_exe() else { return };
        let mut command = std::process::Command::new(program);
        command.args(&args[1..]).envs(settings.iter().map(|(name, value)| (name, value)));
        // `exec` returns only when the new image could not start; the command then runs here.
        let error = command.exec();
        eprintln!("warning: could not restart with {settings:?} ({error}); training may run slower");
    }
    #[cfg(not(unix))]
    let _ = (args, settings);
}
