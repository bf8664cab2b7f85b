//! Writing files so that a crash never leaves a half-written one in place.

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically: into `path` with the extension `partial`, synced to disk,
/// then renamed over `path`. Missing parent folders are created.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)?;
    }
    let partial = path.with_extension("partial");
    let mut file = std::fs::File::create(&partial)?;
    file.write_all(bytes)?;
    file.sync_all()?;
    std::fs::rename(&partial, path)
}

/// A stable 64-bit fingerprint of `bytes` (FNV-1a): the same on every platform and Rust version,
/// unlike std's hasher, so it can name cached artifacts and record which weights a run used.
pub fn fingerprint(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_into_new_folders_and_replaces_whole_files() {
        let dir = std::env::temp_dir().join(format!("jif-atomic-{}", std::process::id()));
        let path = dir.join("a/b/file.json");
        write_atomically(&path, b"first").expect("write");
        write_atomically(&path, b"second").expect("rewrite");
        assert_eq!(std::fs::read(&path).expect("read"), b"second");
        assert!(!path.with_extension("partial").exists(), "no temporary file is left");
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn fingerprint_matches_the_fnv1a_reference_values() {
        assert_eq!(fingerprint(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fingerprint(b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
