//! End-to-end tests live in `tests/`; this library holds what several crates' tests share.

use std::path::Path;

/// Every file below `dir` with its bytes, by relative path, sorted: for comparing two outputs.
pub fn tree_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display())) {
            let path = entry.unwrap_or_else(|e| panic!("{}: {e}", d.display())).path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let name = path.strip_prefix(dir).map(|p| p.display().to_string()).unwrap_or_default();
                let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                out.push((name, bytes));
            }
        }
    }
    out.sort();
    out
}

/// Asserts that two output trees hold the same files with the same bytes, naming any that differ.
pub fn assert_same_tree(a: &Path, b: &Path) {
    let (a, b) = (tree_bytes(a), tree_bytes(b));
    assert_eq!(
        a.iter().map(|f| &f.0).collect::<Vec<_>>(),
        b.iter().map(|f| &f.0).collect::<Vec<_>>(),
        "different files"
    );
    let differing: Vec<&String> = a.iter().zip(&b).filter(|(x, y)| x.1 != y.1).map(|(x, _)| &x.0).collect();
    assert!(differing.is_empty(), "files differ: {differing:?}");
}
