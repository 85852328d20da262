//! The train/validation split, by episode.
//!
//! Deterministic from (seed, episode id): each episode gets a rank key `sha256(seed || id)`.
//! Episodes that already have a side keep it (an episode never changes side because another
//! arrived); unassigned episodes fill the validation side up to `round(val * N)` in key order.
//! With a stratum key (Replace: the plate that held the green apple), the validation count is
//! spread over the strata by largest remainder, so each stratum is represented in proportion.
//!
//! [`assign`] (over [`SplitItem`]s) and [`assign_sides`] (over episode entries) are pure;
//! [`run`] is the command: it reads the dataset folder and rewrites the files that change.

use std::collections::BTreeMap;
use std::path::Path;

use gazeline_formats::dataset::{self, EpisodeEntry};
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

/// The sides of a dataset's episode entries: pure, no file is read or written. `stratify` is
/// the stratum key (`run` accepts only [`STRATUM_GREEN_PLATE`], the one entries record);
/// without it the entries' strata are ignored. Sides already in the entries are kept. The unit
/// is the session: entries of one session (its parts) share a side, ranked by session id.
pub fn assign_sides(
    entries: &[EpisodeEntry],
    val_fraction: f64,
    seed: u64,
    stratify: Option<&str>,
) -> BTreeMap<String, Side> {
    // By session: the parts of a session split at a long stall go to one side together (a
    // whole session is the unit that must not leak between train and validation).
    let mut by_session: BTreeMap<&str, SplitItem> = BTreeMap::new();
    for e in entries {
        let item = by_session
            .entry(e.session_id.as_str())
            .or_insert_with(|| SplitItem {
                id: e.session_id.clone(),
                stratum: stratify.and(e.stratum.clone()),
                current: None,
            });
        item.current = item.current.or(e.split);
    }
    let items: Vec<SplitItem> = by_session.into_values().collect();
    let sides = assign(&items, val_fraction, seed);
    entries
        .iter()
        .filter_map(|e| sides.get(&e.session_id).map(|s| (e.id.clone(), *s)))
        .collect()
}

/// `gazeline split`: assign sides to the dataset's episodes (keeping those they have), write
/// them into the episode entries and rebuild `dataset.json`. Returns id -> side.
pub fn run(
    dataset_dir: &Path,
    val_fraction: f64,
    seed: u64,
    stratify: Option<&str>,
) -> gazeline_base::Result<BTreeMap<String, Side>> {
    check_args(val_fraction, stratify)?;
    let mut entries = dataset::load_episode_entries(dataset_dir)?;
    let sides = assign_sides(&entries, val_fraction, seed, stratify);
    let settings = dataset::SplitSettings {
        seed,
        val_fraction,
        stratify: stratify.map(str::to_string),
    };
    rewrite_dataset(dataset_dir, &mut entries, &sides, &settings)?;
    Ok(sides)
}

/// The command's arguments, refused before any file is read.
fn check_args(val_fraction: f64, stratify: Option<&str>) -> gazeline_base::Result<()> {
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
    Ok(())
}

/// Writes `sides` into the dataset folder: the entries whose side changed, the MCAP files
/// whose recorded side differs, and `dataset.json` with `settings`.
fn rewrite_dataset(
    dataset_dir: &Path,
    entries: &mut [EpisodeEntry],
    sides: &BTreeMap<String, Side>,
    settings: &dataset::SplitSettings,
) -> gazeline_base::Result<()> {
    for e in entries.iter_mut() {
        let side = sides.get(&e.id).copied();
        if e.split != side {
            e.split = side;
            dataset::write_episode_entry(dataset_dir, e)?;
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
    dataset::rebuild_manifest(dataset_dir, settings)?;
    let mut failures = relabelled.into_iter().filter_map(|r| r.err());
    if let Some(first) = failures.next() {
        for other in failures {
            tracing::error!("{other}");
        }
        return Err(first);
    }
    Ok(())
}

/// Make the `episode` metadata `split` of an episode MCAP say `entry.split` (a no-op when it
/// does; the subtask labels come from the episode's Parquet, read without images).
fn relabel_split(dataset_dir: &Path, entry: &EpisodeEntry) -> gazeline_base::Result<()> {
    use gazeline_formats::{frame_table, mcap};
    let mcap_path = dataset_dir.join(&entry.mcap);
    let side = entry.split.map(|s| s.as_str()).unwrap_or("");
    let recorded = mcap::read_episode_metadata(&mcap_path)?;
    if recorded.get("split").map(String::as_str) == Some(side) {
        return Ok(());
    }
    let episode = frame_table::read_episode_with(
        &dataset_dir.join(&entry.parquet),
        frame_table::Images::Skip,
    )?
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

    fn entry(id: &str, stratum: Option<&str>, split: Option<Side>) -> EpisodeEntry {
        EpisodeEntry {
            id: id.to_string(),
            session_id: id.to_string(),
            frames: 10,
            duration_s: 2.0,
            split,
            stratum: stratum.map(str::to_string),
            subtasks: Vec::new(),
            source_files: Vec::new(),
            mcap: format!("episodes/{id}.mcap"),
            parquet: format!("episodes/{id}.parquet"),
            report: format!("reports/{id}.json"),
        }
    }

    fn val_in_stratum(items: &[SplitItem], a: &BTreeMap<String, Side>, stratum: &str) -> usize {
        items
            .iter()
            .filter(|it| it.stratum.as_deref() == Some(stratum) && a[&it.id] == Side::Val)
            .count()
    }

    /// Sides are part of a dataset's identity: the rank key must not change between versions.
    #[test]
    fn rank_key_is_pinned() {
        // The first 8 bytes, big-endian, of sha256(7u64 LE || id) (Python's hashlib agrees).
        assert_eq!(rank_key(7, "replace_s7_0000"), 0xfa27_8d3d_074d_f511);
        assert_eq!(rank_key(0, "ep_0000"), 0xdee4_f446_e288_e104);
    }

    #[test]
    fn order_of_the_items_does_not_matter() {
        let forward = items(30, 3);
        let mut backward = forward.clone();
        backward.reverse();
        assert_eq!(assign(&forward, 0.2, 5), assign(&backward, 0.2, 5));
    }

    #[test]
    fn unequal_strata_get_proportional_shares() {
        // 30 of s0 and 10 of s1 at 10 %: 3 and 1 validation episodes.
        let its: Vec<SplitItem> = (0..40)
            .map(|i| SplitItem {
                id: format!("ep_{i:04}"),
                stratum: Some(if i < 30 { "s0" } else { "s1" }.to_string()),
                current: None,
            })
            .collect();
        for seed in 0..10 {
            let a = assign(&its, 0.1, seed);
            assert_eq!(count(&a, Side::Val), 4, "seed {seed}");
            assert_eq!(val_in_stratum(&its, &a, "s0"), 3, "seed {seed}");
            assert_eq!(val_in_stratum(&its, &a, "s1"), 1, "seed {seed}");
        }
    }

    #[test]
    fn largest_remainder_breaks_ties_by_stratum_name() {
        // Three strata of 5 at 10 %: 1.5 rounds to 2; each share is 0.5, so s0 and s1 get one.
        let its = items(15, 3);
        let a = assign(&its, 0.1, 0);
        assert_eq!(count(&a, Side::Val), 2);
        assert_eq!(val_in_stratum(&its, &a, "s0"), 1);
        assert_eq!(val_in_stratum(&its, &a, "s1"), 1);
        assert_eq!(val_in_stratum(&its, &a, "s2"), 0);
    }

    #[test]
    fn kept_sides_count_against_the_quota() {
        // Two episodes already in val: the new ones fill up to the quota of 4, not 4 more.
        let mut its = items(40, 0);
        its[0].current = Some(Side::Val);
        its[1].current = Some(Side::Val);
        its[2].current = Some(Side::Train);
        let a = assign(&its, 0.1, 0);
        assert_eq!(count(&a, Side::Val), 4);
        assert_eq!(a["ep_0000"], Side::Val);
        assert_eq!(a["ep_0001"], Side::Val);
        assert_eq!(a["ep_0002"], Side::Train);
        // More kept val episodes than the quota stay where they are.
        for it in its.iter_mut().take(6) {
            it.current = Some(Side::Val);
        }
        assert_eq!(count(&assign(&its, 0.1, 0), Side::Val), 6);
    }

    #[test]
    fn stratified_sides_stable_when_episodes_arrive() {
        for seed in 0..5 {
            let first = assign(&items(20, 2), 0.2, seed);
            let mut more = items(40, 2);
            for it in &mut more {
                it.current = first.get(&it.id).copied();
            }
            let second = assign(&more, 0.2, seed);
            for (id, side) in &first {
                assert_eq!(second[id], *side, "seed {seed}: {id} changed side");
            }
            assert_eq!(count(&second, Side::Val), 8, "seed {seed}");
            assert_eq!(val_in_stratum(&more, &second, "s0"), 4, "seed {seed}");
            assert_eq!(val_in_stratum(&more, &second, "s1"), 4, "seed {seed}");
        }
    }

    #[test]
    fn one_more_episode_moves_no_other() {
        let base: Vec<EpisodeEntry> = (0..9)
            .map(|i| entry(&format!("ep_{i:04}"), None, None))
            .collect();
        let first = assign_sides(&base, 0.1, 2, None);
        let mut grown: Vec<EpisodeEntry> = base
            .iter()
            .map(|e| entry(&e.id, None, first.get(&e.id).copied()))
            .collect();
        grown.push(entry("ep_0009", None, None));
        let second = assign_sides(&grown, 0.1, 2, None);
        assert_eq!(second.len(), 10);
        for (id, side) in &first {
            assert_eq!(second[id], *side, "{id} changed side");
        }
        // Nine at 10 % round to one val episode and ten still need one: the new one trains.
        assert_eq!(count(&second, Side::Val), 1);
    }

    #[test]
    fn assign_sides_uses_the_entries_strata_only_when_stratifying() {
        let entries: Vec<EpisodeEntry> = (0..20)
            .map(|i| {
                let plate = if i < 10 { "A" } else { "B" };
                entry(&format!("ep_{i:04}"), Some(plate), None)
            })
            .collect();
        let its = |stratify: bool| -> Vec<SplitItem> {
            entries
                .iter()
                .map(|e| SplitItem {
                    id: e.id.clone(),
                    stratum: e.stratum.clone().filter(|_| stratify),
                    current: None,
                })
                .collect()
        };
        let plain = assign_sides(&entries, 0.2, 4, None);
        assert_eq!(plain, assign(&its(false), 0.2, 4));
        let stratified = assign_sides(&entries, 0.2, 4, Some(STRATUM_GREEN_PLATE));
        assert_eq!(stratified, assign(&its(true), 0.2, 4));
        assert_eq!(val_in_stratum(&its(true), &stratified, "A"), 2);
        assert_eq!(val_in_stratum(&its(true), &stratified, "B"), 2);
    }

    #[test]
    fn assign_sides_keeps_the_entries_sides() {
        let mut entries: Vec<EpisodeEntry> = (0..10)
            .map(|i| entry(&format!("ep_{i:04}"), None, None))
            .collect();
        entries[3].split = Some(Side::Val);
        let sides = assign_sides(&entries, 0.1, 0, None);
        assert_eq!(sides["ep_0003"], Side::Val);
        assert_eq!(count(&sides, Side::Val), 1);
    }

    #[test]
    fn bad_arguments_are_refused() {
        assert!(check_args(1.5, None).is_err());
        assert!(check_args(-0.1, None).is_err());
        assert!(check_args(0.1, Some("colour")).is_err());
        assert!(check_args(0.1, Some(STRATUM_GREEN_PLATE)).is_ok());
        assert!(check_args(0.0, None).is_ok());
    }
}
