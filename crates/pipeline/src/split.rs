//! The train/validation split, by episode.
//!
//! Deterministic from (seed, episode id): each episode gets a rank key `sha256(seed || id)`.
//! Episodes that already have a side keep it (an episode never changes side because another
//! arrived); unassigned episodes fill the validation side up to `round(val * N)` in key order.
//! With a stratum key (Replace: the plate that held the green apple), the validation count is
//! spread over the strata by largest remainder, so each stratum is represented in proportion.

use std::collections::BTreeMap;

use sha2::{Digest, Sha256};

/// The side of an episode (`dataset::Split`, named here for the split's own code).
pub use gazeline_formats::dataset::Split as Side;

/// One episode as the split sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitItem {
    pub id: String,
    /// The stratum value (None when not stratifying or unknown).
    pub stratum: Option<String>,
    /// The side it already has, kept as it is.
    pub current: Option<Side>,
}

/// The rank key of an episode: the first 8 bytes of `sha256(seed as u64 LE || id)`.
pub fn rank_key(seed: u64, id: &str) -> u64 {
    let mut h = Sha256::new();
    h.update(seed.to_le_bytes());
    h.update(id.as_bytes());
    let d = h.finalize();
    u64::from_be_bytes([d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]])
}

/// Assign every item a side. Returns id -> side.
pub fn assign(items: &[SplitItem], val_fraction: f64, seed: u64) -> BTreeMap<String, Side> {
    let mut by_stratum: BTreeMap<Option<String>, Vec<&SplitItem>> = BTreeMap::new();
    for it in items {
        by_stratum.entry(it.stratum.clone()).or_default().push(it);
    }
    let n = items.len();
    let total_val = (val_fraction * n as f64).round() as usize;
    // Largest remainder: floor shares first, then the biggest fractional parts (ties by name).
    let mut quotas: Vec<(Option<String>, usize, f64)> = by_stratum
        .iter()
        .map(|(k, v)| {
            let exact = val_fraction * v.len() as f64;
            (k.clone(), exact.floor() as usize, exact - exact.floor())
        })
        .collect();
    let mut left = total_val.saturating_sub(quotas.iter().map(|q| q.1).sum::<usize>());
    let mut order: Vec<usize> = (0..quotas.len()).collect();
    order.sort_by(|&a, &b| quotas[b].2.total_cmp(&quotas[a].2).then(a.cmp(&b)));
    for i in order {
        if left == 0 {
            break;
        }
        quotas[i].1 += 1;
        left -= 1;
    }

    let mut out = BTreeMap::new();
    for (stratum, quota, _) in quotas {
        let members = &by_stratum[&stratum];
        let already_val = members
            .iter()
            .filter(|m| m.current == Some(Side::Val))
            .count();
        let mut free: Vec<&&SplitItem> = members.iter().filter(|m| m.current.is_none()).collect();
        free.sort_by_key(|m| (rank_key(seed, &m.id), m.id.clone()));
        let mut need = quota.saturating_sub(already_val);
        for m in members.iter().filter(|m| m.current.is_some()) {
            out.insert(m.id.clone(), m.current.unwrap_or(Side::Train));
        }
        for m in free {
            let side = if need > 0 {
                need -= 1;
                Side::Val
            } else {
                Side::Train
            };
            out.insert(m.id.clone(), side);
        }
    }
    out
}

/// The stratum key each episode entry records (from the session's `annotations.toml`).
pub const STRATUM_GREEN_PLATE: &str = "green_plate";

/// `gazeline split`: assign sides to the dataset's episodes (keeping those they have), write
/// them into the episode entries and rebuild `dataset.json`. Returns id -> side.
pub fn run(
    dataset_dir: &std::path::Path,
    val_fraction: f64,
    seed: u64,
    stratify: Option<&str>,
) -> gazeline_base::Result<BTreeMap<String, Side>> {
    if !(0.0..=1.0).contains(&val_fraction) {
        return Err(gazeline_base::Error::Usage(format!(
            "--val must be a fraction in [0, 1], got {val_fraction}"
        )));
    }
    if let Some(key) = stratify.filter(|k| *k != STRATUM_GREEN_PLATE) {
        return Err(gazeline_base::Error::Usage(format!(
            "--stratify {key:?}: episodes record one stratum, {STRATUM_GREEN_PLATE:?} (the plate \
             that held the green apple, from annotations.toml)"
        )));
    }
    let mut entries = gazeline_formats::dataset::load_episode_entries(dataset_dir)?;
    let items: Vec<SplitItem> = entries
        .iter()
        .map(|e| SplitItem {
            id: e.id.clone(),
            stratum: stratify.and(e.stratum.clone()),
            current: e.split,
        })
        .collect();
    let sides = assign(&items, val_fraction, seed);
    for e in &mut entries {
        let side = sides.get(&e.id).copied();
        if e.split != side {
            e.split = side;
            gazeline_formats::dataset::write_episode_entry(dataset_dir, e)?;
        }
    }
    // The MCAP records the side too: relabel those that say otherwise (compared with the file
    // itself, so an earlier interrupted run is repaired as well). One failure does not stop
    // the others; the first is returned after the manifest is rebuilt, the others are logged.
    let relabelled: Vec<gazeline_base::Result<()>> = {
        use rayon::prelude::*;
        entries
            .par_iter()
            .map(|e| relabel_split(dataset_dir, e))
            .collect()
    };
    gazeline_formats::dataset::rebuild_manifest(
        dataset_dir,
        &gazeline_formats::dataset::SplitSettings {
            seed,
            val_fraction,
            stratify: stratify.map(str::to_string),
        },
    )?;
    let mut failures = relabelled.into_iter().filter_map(|r| r.err());
    if let Some(first) = failures.next() {
        for other in failures {
            tracing::error!("{other}");
        }
        return Err(first);
    }
    Ok(sides)
}

/// Make the `episode` metadata `split` of an episode MCAP say `entry.split` (a no-op when it
/// does; the subtask labels come from the episode's Parquet, read without images).
fn relabel_split(
    dataset_dir: &std::path::Path,
    entry: &gazeline_formats::dataset::EpisodeEntry,
) -> gazeline_base::Result<()> {
    use gazeline_formats::{frame_table, mcap};
    let mcap_path = dataset_dir.join(&entry.mcap);
    let side = entry.split.map(|s| s.as_str()).unwrap_or("");
    let recorded = mcap::read_episode_metadata(&mcap_path)?;
    if recorded.get("split").map(String::as_str) == Some(side) {
        return Ok(());
    }
    let episode =
        frame_table::read_episode_with(&dataset_dir.join(&entry.parquet), frame_table::Images::Skip)?
            .into_episode();
    mcap::relabel(&mcap_path, &episode, entry.split)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn items(n: usize, strata: usize) -> Vec<SplitItem> {
        (0..n)
            .map(|i| SplitItem {
                id: format!("ep_{i:04}"),
                stratum: (strata > 0).then(|| format!("s{}", i % strata)),
                current: None,
            })
            .collect()
    }

    fn count(m: &BTreeMap<String, Side>, s: Side) -> usize {
        m.values().filter(|v| **v == s).count()
    }

    #[test]
    fn exact_counts() {
        let a = assign(&items(40, 0), 0.1, 0);
        assert_eq!((count(&a, Side::Train), count(&a, Side::Val)), (36, 4));
        let a = assign(&items(40, 2), 0.1, 7);
        assert_eq!(count(&a, Side::Val), 4);
        // Two per stratum.
        let val_s0 = a
            .iter()
            .filter(|(k, v)| **v == Side::Val && k[3..].parse::<usize>().unwrap() % 2 == 0)
            .count();
        assert_eq!(val_s0, 2);
        let a = assign(&items(3, 0), 0.1, 0);
        assert_eq!(count(&a, Side::Val), 0);
    }

    #[test]
    fn deterministic_and_seeded() {
        let a = assign(&items(40, 0), 0.1, 0);
        assert_eq!(a, assign(&items(40, 0), 0.1, 0));
        assert_ne!(a, assign(&items(40, 0), 0.1, 1));
    }

    #[test]
    fn stable_when_episodes_arrive() {
        let first = assign(&items(20, 0), 0.1, 3);
        let mut more = items(40, 0);
        for it in &mut more {
            it.current = first.get(&it.id).copied();
        }
        let second = assign(&more, 0.1, 3);
        for (id, side) in &first {
            assert_eq!(second[id], *side, "{id} changed side");
        }
        assert_eq!(count(&second, Side::Val), 4);
    }
}
