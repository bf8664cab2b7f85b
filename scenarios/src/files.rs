//! Writing files so that a crash never leaves a half-written one in place, and one writer per
//! output folder.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically: into a temporary file of a unique name in `path`'s folder,
/// synced to disk, renamed over `path`, and the folder synced. The temporary file is removed on
/// any error. Missing parent folders are created.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent)?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut temporary = tempfile::Builder::new().prefix(&format!(".{name}.")).suffix(".partial").tempfile_in(parent)?;
    temporary.write_all(bytes)?;
    temporary.as_file().sync_all()?;
    temporary.persist(path).map_err(|e| e.error)?;
    // The rename is durable once the folder's entry is.
    File::open(parent)?.sync_all()
}

/// The fields where two JSON values differ, one line each (`path: stored -> expected`), for
/// errors that must say what differs rather than print both values whole.
pub fn json_differences(stored: &serde_json::Value, expected: &serde_json::Value) -> Vec<String> {
    fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        use serde_json::Value;
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                for key in keys {
                    let null = Value::Null;
                    let at = if path.is_empty() { key.clone() } else { format!("{path}.{key}") };
                    walk(&at, x.get(key).unwrap_or(&null), y.get(key).unwrap_or(&null), out);
                }
            }
            (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
                for (i, (p, q)) in x.iter().zip(y).enumerate() {
                    walk(&format!("{path}[{i}]"), p, q, out);
                }
            }
            _ if a != b => out.push(format!("`{path}`: {a} -> {b}")),
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk("", stored, expected, &mut out);
    out
}

/// The fields where `stored` differs from `expected`, one indented line each, for an error that
/// follows it with "it differs in".
pub fn differing_fields<T: serde::Serialize>(stored: &T, expected: &T) -> String {
    let json = |value: &T| serde_json::to_value(value).unwrap_or_default();
    json_differences(&json(stored), &json(expected)).join("\n  ")
}

/// The lock file of an output folder.
pub const LOCK_FILE: &str = ".lock";

/// An output folder that another process is writing.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error(
        "{} is in use by another process (pid {holder}, from {}); wait for it to finish or write elsewhere",
        dir.display(),
        lock.display()
    )]
    Held { dir: PathBuf, lock: PathBuf, holder: String },
    #[error("cannot lock {}: {source}", lock.display())]
    Io {
        lock: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// An advisory lock on an output folder (`.lock` in it, holding the owner's pid), held until
/// dropped. The kernel releases it when the process dies, so a killed run never leaves a stale one.
#[derive(Debug)]
pub struct FolderLock {
    file: File,
}

impl FolderLock {
    /// Takes the lock of `dir` (created if missing), or says which process holds it.
    pub fn acquire(dir: &Path) -> Result<Self, LockError> {
        let lock = dir.join(LOCK_FILE);
        let io = |source| LockError::Io { lock: lock.clone(), source };
        std::fs::create_dir_all(dir).map_err(io)?;
        let mut file =
            OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&lock).map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = if holder.trim().is_empty() { "unknown".to_owned() } else { holder.trim().to_owned() };
                return Err(LockError::Held { dir: dir.to_owned(), lock, holder });
            }
            Err(std::fs::TryLockError::Error(source)) => return Err(io(source)),
        }
        file.set_len(0).map_err(io)?;
        file.write_all(std::process::id().to_string().as_bytes()).map_err(io)?;
        // A writer killed mid-write (SIGKILL runs no destructor) leaves its temporary behind;
        // with the lock held, nobody else is writing here.
        remove_stale_temporaries(dir).map_err(io)?;
        Ok(Self { file })
    }
}

/// Removes the temporaries of [`write_atomically`] (`.<name>.<random>.partial`) below `dir`,
/// leaving alone any subfolder with a lock of its own, which another writer may hold.
fn remove_stale_temporaries(dir: &Path) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if path.is_dir() {
            if !path.join(LOCK_FILE).exists() {
                remove_stale_temporaries(&path)?;
            }
        } else if name.starts_with('.') && name.ends_with(".partial") {
            std::fs::remove_file(&path)?;
        }
    }
    Ok(())
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        // Emptied before release, so that a finished folder's bytes do not depend on a pid.
        let _ = self.file.set_len(0);
        let _ = self.file.rewind();
        let _ = self.file.unlock();
    }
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
        let left: Vec<_> =
            std::fs::read_dir(dir.join("a/b")).expect("list").map(|e| e.expect("entry").file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("file.json")], "no temporary file is left");
        std::fs::remove_dir_all(&dir).expect("clean up");
    }

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("target");
        write_atomically(&path, b"old").expect("write");
        // A folder where the file should go: the rename fails.
        let blocked = dir.path().join("blocked");
        std::fs::create_dir_all(blocked.join("inside")).expect("dir");
        assert!(write_atomically(&blocked, b"new").is_err());
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .expect("list")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.ends_with(".partial")), "{names:?}");
        assert_eq!(std::fs::read(&path).expect("read"), b"old");
    }

    #[test]
    fn a_second_writer_is_refused_with_the_holders_pid_until_the_first_lets_go() {
        let dir = tempfile::tempdir().expect("dir");
        let out = dir.path().join("out");
        let first = FolderLock::acquire(&out).expect("first lock");
        let err = FolderLock::acquire(&out).expect_err("second lock").to_string();
        assert!(err.contains(&format!("pid {}", std::process::id())) && err.contains("in use"), "{err}");
        drop(first);
        assert_eq!(std::fs::read(out.join(LOCK_FILE)).expect("lock file"), b"", "emptied on release");
        FolderLock::acquire(&out).expect("free again");
    }

    #[test]
    fn taking_the_lock_removes_the_temporaries_a_killed_writer_left() {
        let dir = tempfile::tempdir().expect("dir");
        let out = dir.path().join("out");
        let stale = out.join("meta/.stats.json.a1B2c3.partial");
        let kept = out.join("meta/stats.json");
        let nested = out.join("inner/.x.q9.partial");
        // The inner folder has a writer of its own, in the middle of a write.
        let _inner = FolderLock::acquire(&out.join("inner")).expect("inner lock");
        for path in [&stale, &kept, &nested] {
            std::fs::create_dir_all(path.parent().expect("parent")).expect("dir");
            std::fs::write(path, b"x").expect("write");
        }
        let _lock = FolderLock::acquire(&out).expect("lock");
        assert!(!stale.exists(), "the stale temporary is gone");
        assert!(kept.exists() && nested.exists(), "other files and a locked subfolder's are left");
    }

    #[test]
    fn json_differences_name_each_differing_field_once() {
        let a = serde_json::json!({"policy": {"k": 8, "views": [1, 2]}, "lr": 0.1, "same": "x"});
        let b = serde_json::json!({"policy": {"k": 16, "views": [1, 3]}, "lr": 0.1, "same": "x", "new": true});
        assert_eq!(
            json_differences(&a, &b),
            vec!["`new`: null -> true", "`policy.k`: 8 -> 16", "`policy.views[1]`: 2 -> 3"]
        );
        assert!(json_differences(&a, &a).is_empty());
    }

    #[test]
    fn fingerprint_matches_the_fnv1a_reference_values() {
        assert_eq!(fingerprint(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fingerprint(b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
