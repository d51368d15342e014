//! The documentation's references resolve: every markdown link `[text](path)`
//! and every file path the docs name in backticks (`src/...`, `tests/...`,
//! `calibration/...`, ...) exists, relative to the repository or to the doc.

use std::path::Path;

/// The top-level directories a named path starts with.
const ROOTS: [&str; 11] = [
    "src/",
    "tests/",
    "calibration/",
    "firmware/",
    "firmware-protocol/",
    "hil-sim/",
    "scripts/",
    "benches/",
    "bench/",
    ".ci/",
    "boards/",
];

/// The markdown links and backticked paths of `text`, with their line numbers.
fn references(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let mut rest = line;
        while let Some(at) = rest.find("](") {
            let after = &rest[at + 2..];
            let Some(end) = after.find(')') else { break };
            let target = after[..end].split('#').next().unwrap_or("");
            if !target.is_empty() && !target.contains("://") && !target.starts_with("mailto:") {
                out.push((k + 1, target.to_string()));
            }
            rest = &after[end..];
        }
        for (i, quoted) in line.split('`').enumerate() {
            let named = i % 2 == 1 && !quoted.contains(' ') && !quoted.contains('*') && !quoted.contains('<');
            if named && ROOTS.iter().any(|r| quoted.starts_with(r)) {
                out.push((k + 1, quoted.trim_end_matches([',', '.', ':']).to_string()));
            }
        }
    }
    out
}

#[test]
fn every_reference_in_the_docs_resolves() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut checked = 0;
    for doc in [
        "README.md",
        "calibration/README.md",
        "firmware-protocol/README.md",
        "firmware/README.md",
    ] {
        let path = root.join(doc);
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{doc}: {e}"));
        let base = path.parent().expect("a parent");
        for (line, target) in references(&text) {
            assert!(
                root.join(&target).exists() || base.join(&target).exists(),
                "{doc}:{line}: `{target}` does not exist"
            );
            checked += 1;
        }
    }
    assert!(
        checked > 20,
        "only {checked} references found: the check would prove little"
    );
}
