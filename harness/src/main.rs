//! `harness`: the JIF bench command line.

/// mimalloc keeps freed pages for reuse; glibc's malloc hands the large buffers of each training
/// step back to the kernel and faults them in again.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    if args.len() > 1 && std::env::var_os(CANDLE_THREADS).is_none() {
        one_candle_thread(&args);
    }
    policies::tune_matrix_products();
    // The command runs on one of rayon's threads: candle's gemm and the learning kernels split
    // large ops over rayon's pool, and from outside the pool every split is a hand-off to a worker
    // and a wake-up back, where a worker runs its own share (a JIF step on two threads: 7% faster).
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

/// Starts this command again with one candle thread, in place of this process (same pid, same
/// terminal). candle runs large elementwise ops on a global pool of its own, with one spinning
/// thread per extra core and one caller served at a time, beside rayon's pool where gemm and the
/// learning kernels already split their work. A sweep runs one artifact per core, so its workers
/// would queue on that pool while its thread takes their cores (two policies side by side trained
/// at half the speed of one alone); a JIF step on two threads runs its two encoders side by side
/// and was 12% faster without it. candle reads the variable once, when the pool starts, and the
/// environment of a running process cannot be changed safely.
fn one_candle_thread(args: &[std::ffi::OsString]) {
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        let Ok(program) = std::env::current_exe() else { return };
        // `exec` returns only when the new image could not start; the sweep then runs here.
        let error = std::process::Command::new(program).args(&args[1..]).env(CANDLE_THREADS, "1").exec();
        eprintln!("warning: could not restart with {CANDLE_THREADS}=1 ({error}); candle may share its pool");
    }
    #[cfg(not(unix))]
    let _ = args;
}
