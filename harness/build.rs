//! Fingerprints the code that makes the sweep's artifacts (the sources of every crate the harness
//! runs, the scene assets and the locked dependency versions), so that a cached demo set, encoder
//! or policy made by other code is never reused.

use std::path::{Path, PathBuf};

const INPUTS: [&str; 8] = [
    "../scenarios/src",
    "../sim/src",
    "../datasets/src",
    "../kernels/src",
    "../policies/src",
    "src",
    "../assets",
    "../Cargo.lock",
];

fn files(path: &Path, out: &mut Vec<PathBuf>) {
    if path.is_dir() {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
            .map(|dir| dir.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        entries.sort();
        for entry in entries {
            files(&entry, out);
        }
    } else if path.is_file() {
        out.push(path.to_owned());
    }
}

fn main() {
    let mut all = Vec::new();
    for input in INPUTS {
        println!("cargo:rerun-if-changed={input}");
        files(Path::new(input), &mut all);
    }
    // FNV-1a over each file's path and bytes, as `scenarios::fingerprint` computes it.
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for file in &all {
        let bytes = std::fs::read(file).unwrap_or_default();
        for &b in file.to_string_lossy().as_bytes().iter().chain(&bytes) {
            hash = (hash ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    println!("cargo:rustc-env=JIF_CODE_FINGERPRINT={hash:016x}");
}
