//! A campaign in shares (`campaign --shard K/N`) and their merge
//! (`campaign merge`): the (case, draw) pairs dealt round-robin, so that
//! every share has a like mix of cases; a shard's directory says what it
//! is in `shard.json`, written before it starts, so that a shard that did
//! not finish is known by its missing draws. The merge checks that the
//! shards are of one campaign and together the whole of it, and gives the
//! rows one process writes: each draw is seeded by its case and index
//! alone, whichever process runs it.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::{Campaign, Design, Outcome, Strategy};

/// File name of a shard's manifest.
pub const MANIFEST: &str = "shard.json";

/// The K-th of N shares of a campaign's pairs (K from 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Share {
    /// Which share, 1..=n.
    pub k: usize,
    /// Of how many.
    pub n: usize,
}

/// What a shard's directory holds: its campaign's settings and its share.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// tetherlab's version that ran it.
    pub version: String,
    /// The campaign's seed.
    pub seed: u64,
    /// Draws per case.
    pub draws_per_case: usize,
    /// The cases, in order.
    pub cases: Vec<String>,
    /// The nominal rig, the spread and the closed loop's settings, as JSON.
    pub settings: serde_json::Value,
    /// Its share.
    pub share: Share,
}

/// Why shards do not merge.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    /// A directory without a readable manifest.
    #[error("{dir}: not a campaign shard ({MANIFEST}: {why})")]
    NotAShard {
        /// The directory.
        dir: PathBuf,
        /// What was wrong.
        why: String,
    },
    /// Two shards of different campaigns.
    #[error("{a} and {b} are not shards of one campaign: their {what} differ ({va} against {vb})")]
    Differ {
        /// The first shard.
        a: PathBuf,
        /// The other.
        b: PathBuf,
        /// Which setting.
        what: &'static str,
        /// Its value in the first.
        va: String,
        /// In the other.
        vb: String,
    },
    /// Two shards with the same share.
    #[error("{a} and {b} are both share {k}/{n}: the shares overlap")]
    Overlap {
        /// The first.
        a: PathBuf,
        /// The other.
        b: PathBuf,
        /// The share.
        k: usize,
        /// Of how many.
        n: usize,
    },
    /// Shares not given.
    #[error("shares {missing:?} of {n} are missing: give every shard's directory")]
    Missing {
        /// Which.
        missing: Vec<usize>,
        /// Of how many.
        n: usize,
    },
    /// A shard that did not finish.
    #[error("{dir} (share {k}/{n}) did not finish: {count} of its {expected} draws are missing ({list})")]
    Unfinished {
        /// The shard.
        dir: PathBuf,
        /// Its share.
        k: usize,
        /// Of how many.
        n: usize,
        /// Draws missing.
        count: usize,
        /// Draws it should have.
        expected: usize,
        /// Which, `case draw`.
        list: String,
    },
    /// Rows that are not the shard's.
    #[error("{dir}: campaign.csv {why}")]
    BadRows {
        /// The shard.
        dir: PathBuf,
        /// What is wrong.
        why: String,
    },
}

impl Share {
    /// The whole campaign.
    pub const WHOLE: Share = Share { k: 1, n: 1 };

    /// `K/N`, with 1 ≤ K ≤ N.
    pub fn parse(s: &str) -> Result<Self, String> {
        let bad = || format!("--shard {s}: expected K/N with 1 <= K <= N, e.g. 2/4");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (k, n): (usize, usize) = (
            k.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if k == 0 || k > n {
            return Err(bad());
        }
        Ok(Self { k, n })
    }

    /// This share's `(case index, draw)` pairs of `cases` × `draws`, dealt
    /// round-robin in case-major order.
    pub fn pairs(self, cases: usize, draws: usize) -> Vec<(usize, usize)> {
        (0..cases)
            .flat_map(|c| (0..draws).map(move |d| (c, d)))
            .enumerate()
            .filter(|(i, _)| i % self.n == self.k - 1)
            .map(|(_, p)| p)
            .collect()
    }
}

/// The manifest of `c`'s share `share`, over `designs`.
pub fn manifest(c: &Campaign, designs: &[Design], share: Share) -> Manifest {
    Manifest {
        version: env!("CARGO_PKG_VERSION").to_string(),
        seed: c.seed,
        draws_per_case: c.draws,
        cases: super::case_labels(c, designs),
        settings: serde_json::json!({
            "nominal": c.nominal,
            "designs": designs,
            "mismatch": c.mismatch,
            "loop": c.loop_cfg,
        }),
        share,
    }
}

/// Reads the shards in `dirs` and checks they are the whole of one
/// campaign, each finished; returns their manifest (share 1/1) and every
/// row, sorted as one process sorts them.
pub fn merge(dirs: &[PathBuf]) -> Result<(Manifest, Vec<Outcome>), MergeError> {
    let shards: Vec<(PathBuf, Manifest)> = dirs
        .iter()
        .map(|d| read_manifest(d).map(|m| (d.clone(), m)))
        .collect::<Result<_, _>>()?;
    let Some((first_dir, first)) = shards.first() else {
        return Err(MergeError::Missing { missing: vec![1], n: 1 });
    };
    for (dir, m) in &shards[1..] {
        same_campaign(first_dir, first, dir, m)?;
    }
    covers_all(&shards)?;
    let mut rows = Vec::new();
    for (dir, m) in &shards {
        rows.extend(shard_rows(dir, m)?);
    }
    rows.sort_by(|a, b| (&a.case, a.draw, a.strategy).cmp(&(&b.case, b.draw, b.strategy)));
    let mut whole = first.clone();
    whole.share = Share::WHOLE;
    Ok((whole, rows))
}

fn read_manifest(dir: &Path) -> Result<Manifest, MergeError> {
    let not = |why: String| MergeError::NotAShard {
        dir: dir.to_path_buf(),
        why,
    };
    let text = std::fs::read_to_string(dir.join(MANIFEST)).map_err(|e| not(e.to_string()))?;
    serde_json::from_str(&text).map_err(|e| not(e.to_string()))
}

fn same_campaign(a: &Path, ma: &Manifest, b: &Path, mb: &Manifest) -> Result<(), MergeError> {
    let checks: [(&'static str, String, String); 6] = [
        ("versions", ma.version.clone(), mb.version.clone()),
        ("seeds", ma.seed.to_string(), mb.seed.to_string()),
        (
            "draws per case",
            ma.draws_per_case.to_string(),
            mb.draws_per_case.to_string(),
        ),
        ("cases", ma.cases.join(","), mb.cases.join(",")),
        (
            "rig, spread or loop settings",
            ma.settings.to_string(),
            mb.settings.to_string(),
        ),
        ("share counts", ma.share.n.to_string(), mb.share.n.to_string()),
    ];
    for (what, va, vb) in checks {
        if va != vb {
            let (va, vb) = if what.starts_with("rig") {
                first_difference(&ma.settings, &mb.settings)
            } else {
                (va, vb)
            };
            return Err(MergeError::Differ {
                a: a.to_path_buf(),
                b: b.to_path_buf(),
                what,
                va,
                vb,
            });
        }
    }
    Ok(())
}

/// The first setting that differs, `key = value` on each side.
fn first_difference(a: &serde_json::Value, b: &serde_json::Value) -> (String, String) {
    fn walk(a: &serde_json::Value, b: &serde_json::Value, path: String) -> Option<(String, String)> {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => x
                .iter()
                .find_map(|(k, va)| walk(va, y.get(k).unwrap_or(&serde_json::Value::Null), format!("{path}.{k}"))),
            _ if a != b => Some((format!("{path} = {a}"), format!("{path} = {b}"))),
            _ => None,
        }
    }
    walk(a, b, String::new()).unwrap_or_else(|| (a.to_string(), b.to_string()))
}

fn covers_all(shards: &[(PathBuf, Manifest)]) -> Result<(), MergeError> {
    let n = shards[0].1.share.n;
    let mut seen: Vec<Option<&Path>> = vec![None; n + 1];
    for (dir, m) in shards {
        if let Some(other) = seen[m.share.k] {
            return Err(MergeError::Overlap {
                a: other.to_path_buf(),
                b: dir.clone(),
                k: m.share.k,
                n,
            });
        }
        seen[m.share.k] = Some(dir);
    }
    let missing: Vec<usize> = (1..=n).filter(|&k| seen[k].is_none()).collect();
    if missing.is_empty() {
        Ok(())
    } else {
        Err(MergeError::Missing { missing, n })
    }
}

/// A finished shard's rows, checked to be exactly its share's; an
/// unfinished one (no campaign.csv) is reported with the draws its
/// campaign.partial.csv lacks.
fn shard_rows(dir: &Path, m: &Manifest) -> Result<Vec<Outcome>, MergeError> {
    let expected: BTreeSet<(String, usize)> = m
        .share
        .pairs(m.cases.len(), m.draws_per_case)
        .into_iter()
        .map(|(c, d)| (m.cases[c].clone(), d))
        .collect();
    let pairs =
        |rows: &[Outcome]| -> BTreeSet<(String, usize)> { rows.iter().map(|o| (o.case.clone(), o.draw)).collect() };
    let finished = dir.join("campaign.csv");
    if !finished.is_file() {
        let partial = read_rows(&dir.join("campaign.partial.csv")).unwrap_or_default();
        let missing: Vec<String> = expected
            .difference(&pairs(&partial))
            .map(|(c, d)| format!("{c} draw {d}"))
            .collect();
        return Err(MergeError::Unfinished {
            dir: dir.to_path_buf(),
            k: m.share.k,
            n: m.share.n,
            count: missing.len(),
            expected: expected.len(),
            list: abbreviated(&missing),
        });
    }
    let bad = |why: String| MergeError::BadRows {
        dir: dir.to_path_buf(),
        why,
    };
    let rows = read_rows(&finished).map_err(bad)?;
    let have = pairs(&rows);
    if have != expected {
        let extra: Vec<String> = have
            .difference(&expected)
            .map(|(c, d)| format!("{c} draw {d}"))
            .collect();
        let lacking: Vec<String> = expected
            .difference(&have)
            .map(|(c, d)| format!("{c} draw {d}"))
            .collect();
        return Err(bad(format!(
            "is not its share's: it holds {} not in share {}/{} and lacks {}",
            abbreviated(&extra),
            m.share.k,
            m.share.n,
            abbreviated(&lacking)
        )));
    }
    if rows.len() != expected.len() * Strategy::ALL.len() {
        return Err(bad(format!(
            "has {} rows, expected {} (4 strategies per draw)",
            rows.len(),
            expected.len() * Strategy::ALL.len()
        )));
    }
    Ok(rows)
}

fn read_rows(path: &Path) -> Result<Vec<Outcome>, String> {
    let mut r = csv::Reader::from_path(path).map_err(|e| format!("cannot be read: {e}"))?;
    r.deserialize()
        .enumerate()
        .map(|(i, row)| row.map_err(|e| format!("line {}: {e}", i + 2)))
        .collect()
}

fn abbreviated(items: &[String]) -> String {
    const SHOWN: usize = 12;
    let mut s = items.iter().take(SHOWN).cloned().collect::<Vec<_>>().join(", ");
    if items.len() > SHOWN {
        s.push_str(&format!(", and {} more", items.len() - SHOWN));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shares_deal_every_pair_once() {
        for n in [1, 2, 4, 7, 13] {
            let mut all: Vec<(usize, usize)> = (1..=n).flat_map(|k| Share { k, n }.pairs(3, 5)).collect();
            all.sort_unstable();
            let whole = Share::WHOLE.pairs(3, 5);
            assert_eq!(all, whole, "{n} shares");
        }
        assert_eq!(Share { k: 2, n: 4 }.pairs(2, 4), vec![(0, 1), (1, 1)]);
    }

    #[test]
    fn a_share_is_k_of_n() {
        assert_eq!(Share::parse("3/7"), Ok(Share { k: 3, n: 7 }));
        for bad in ["0/4", "5/4", "4", "a/b", "1/0", ""] {
            assert!(Share::parse(bad).is_err(), "{bad}");
        }
    }
}
