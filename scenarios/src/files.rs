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
}
