//! Shares of work for batch engines: `--shard K/N|auto` of `ingest` and `export`, a fixed share
//! or the share of this array task read from the engine's environment.
//!
//! - Slurm job arrays (`sbatch --array=0-3`): `SLURM_ARRAY_TASK_ID` with
//!   `SLURM_ARRAY_TASK_COUNT`, or with `SLURM_ARRAY_TASK_MIN` / `SLURM_ARRAY_TASK_MAX` (and
//!   `SLURM_ARRAY_TASK_STEP`): K = (ID - MIN) / STEP + 1, N = COUNT. The array must be one
//!   range (`0-3`, `1-8`, `0-15:1`, with or without a `%` throttle); a list like `0-3,7` is refused.
//!   With `--shard-count N` or `GAZELINE_SHARD_COUNT=N` the task id is the 0-based shard index
//!   itself (K = ID + 1), which lets one failed index be re-run alone: `sbatch --array=2`.
//! - Kubernetes Indexed Jobs: `JOB_COMPLETION_INDEX` (0-based) is K - 1; the count is not in
//!   the environment, so it comes from `--shard-count N` or `GAZELINE_SHARD_COUNT` (the
//!   manifest in `deploy/` sets it to `.spec.completions`).
//!
//! Missing or inconsistent values are refused with what was found and what is expected.

use std::collections::BTreeMap;
use std::ops::Range;
use std::path::Path;
use std::str::FromStr;

use crate::error::{Error, Result};

/// A share of some work: `--shard K/N`, 1-based K. Ingest takes the sessions whose id hashes to
/// K; export takes the K-th contiguous range of its episodes ([`Shard::range`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub k: u32,
    pub n: u32,
}

impl FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| format!("expected K/N like 2/8, got {s:?}"))?;
        let k: u32 = k
            .trim()
            .parse()
            .map_err(|_| format!("K in {s:?} is not a number"))?;
        let n: u32 = n
            .trim()
            .parse()
            .map_err(|_| format!("N in {s:?} is not a number"))?;
        if n == 0 || k == 0 || k > n {
            return Err(format!("need 1 <= K <= N in --shard K/N, got {s:?}"));
        }
        Ok(Shard { k, n })
    }
}

impl Shard {
    /// This shard's share of `len` items in order: a contiguous range, the shares as equal as
    /// can be.
    pub fn range(&self, len: usize) -> Range<usize> {
        let (k, n) = (self.k as usize, self.n as usize);
        len * (k - 1) / n..len * k / n
    }
}

/// Each shard index of `1..=count` given once (`what` names the kind of shard in the
/// messages); a missing one is an error saying `hint`, unless `allow_missing`. Shared by the
/// merge of dataset shards and of export shards.
pub fn check_indices<'a>(
    what: &str,
    count: u32,
    shards: impl IntoIterator<Item = (u32, &'a Path)>,
    allow_missing: bool,
    hint: &str,
) -> Result<()> {
    let mut seen: BTreeMap<u32, &Path> = BTreeMap::new();
    for (k, dir) in shards {
        if let Some(before) = seen.insert(k, dir) {
            return Err(Error::Usage(format!(
                "{what} {k}/{count} is given twice: {} and {}",
                before.display(),
                dir.display()
            )));
        }
    }
    let missing: Vec<String> = (1..=count)
        .filter(|k| !seen.contains_key(k))
        .map(|k| format!("{k}/{count}"))
        .collect();
    if !missing.is_empty() && !allow_missing {
        return Err(Error::Usage(format!(
            "{what}(s) {} missing: {hint}",
            missing.join(", ")
        )));
    }
    Ok(())
}

/// The environment variable that gives the shard count where the engine does not.
pub const COUNT_ENV: &str = "GAZELINE_SHARD_COUNT";

/// What `--shard` was given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShardArg {
    Fixed(Shard),
    Auto,
}

impl FromStr for ShardArg {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        if s.trim() == "auto" {
            return Ok(ShardArg::Auto);
        }
        Shard::from_str(s).map(ShardArg::Fixed).map_err(|e| {
            format!("{e}, or `auto` (from SLURM_ARRAY_TASK_* or JOB_COMPLETION_INDEX)")
        })
    }
}

/// The shard to take: `--shard` (and `--shard-count`) resolved against the process
/// environment.
pub fn resolve(shard: Option<ShardArg>, count: Option<u32>) -> Result<Option<Shard>> {
    match shard {
        None => {
            if count.is_some() {
                return Err(Error::Usage(
                    "--shard-count is only used with --shard auto".into(),
                ));
            }
            Ok(None)
        }
        Some(ShardArg::Fixed(s)) => {
            if let Some(n) = count.filter(|n| *n != s.n) {
                return Err(Error::Usage(format!(
                    "--shard {}/{} but --shard-count {n}",
                    s.k, s.n
                )));
            }
            Ok(Some(s))
        }
        Some(ShardArg::Auto) => {
            let shard = from_env(|name| std::env::var(name).ok(), count)
                .map_err(|e| Error::Usage(format!("--shard auto: {e}")))?;
            tracing::info!("--shard auto: shard {}/{}", shard.k, shard.n);
            Ok(Some(shard))
        }
    }
}

/// The shard from the engine's variables (`var` looks one up); `count` is `--shard-count`.
pub fn from_env(
    var: impl Fn(&str) -> Option<String>,
    count: Option<u32>,
) -> std::result::Result<Shard, String> {
    let number = |name: &str| -> std::result::Result<Option<i64>, String> {
        match var(name) {
            None => Ok(None),
            Some(v) => v
                .trim()
                .parse::<i64>()
                .map(Some)
                .map_err(|_| format!("{name}={v:?} is not a whole number")),
        }
    };
    let slurm_id = number("SLURM_ARRAY_TASK_ID")?;
    let k8s_index = number("JOB_COMPLETION_INDEX")?;
    let env_count = match var(COUNT_ENV) {
        None => None,
        Some(v) => Some(
            v.trim()
                .parse::<u32>()
                .map_err(|_| format!("{COUNT_ENV}={v:?} is not a whole number"))?,
        ),
    };
    if let (Some(a), Some(b)) = (count, env_count) {
        if a != b {
            return Err(format!("--shard-count {a} but {COUNT_ENV}={b}"));
        }
    }
    let given_count = count.or(env_count);
    let (k0, n, engine) = match (slurm_id, k8s_index) {
        (Some(_), Some(_)) => {
            return Err(
                "both SLURM_ARRAY_TASK_ID and JOB_COMPLETION_INDEX are set: cannot tell which \
                 engine runs this task; unset one, or give --shard K/N"
                    .into(),
            )
        }
        (Some(id), None) => {
            let (k0, n) = slurm_share(id, &number, given_count)?;
            (k0, n, "Slurm")
        }
        (None, Some(index)) => {
            let n = given_count.ok_or_else(|| {
                format!(
                    "JOB_COMPLETION_INDEX={index} is set (a Kubernetes Indexed Job) but not the \
                     count: pass --shard-count N or set {COUNT_ENV} (= the Job's completions)"
                )
            })?;
            (index, i64::from(n), "Kubernetes")
        }
        (None, None) => {
            return Err(
                "no array task in the environment: expected SLURM_ARRAY_TASK_ID (an sbatch \
                 --array job) or JOB_COMPLETION_INDEX (a Kubernetes Indexed Job); outside an \
                 engine give --shard K/N"
                    .into(),
            )
        }
    };
    if n < 1 || n > i64::from(u32::MAX) {
        return Err(format!("{engine}: shard count {n}, expected at least 1"));
    }
    if k0 < 0 || k0 >= n {
        return Err(format!(
            "{engine}: task index {k0} is outside 0..{n} (the count is {n})"
        ));
    }
    Ok(Shard {
        k: (k0 + 1) as u32,
        n: n as u32,
    })
}

/// Slurm: (0-based position of this task, count). With a count given (`--shard-count` or
/// `GAZELINE_SHARD_COUNT`) the task id itself is the 0-based shard index, so one failed index
/// can be re-run alone (`sbatch --array=2 ...`); without it the array's own range (one
/// contiguous range) defines both.
fn slurm_share(
    id: i64,
    number: &dyn Fn(&str) -> std::result::Result<Option<i64>, String>,
    given_count: Option<u32>,
) -> std::result::Result<(i64, i64), String> {
    if let Some(n) = given_count {
        return Ok((id, i64::from(n)));
    }
    let min = number("SLURM_ARRAY_TASK_MIN")?;
    let max = number("SLURM_ARRAY_TASK_MAX")?;
    let step = number("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1);
    let count = number("SLURM_ARRAY_TASK_COUNT")?;
    if step < 1 {
        return Err(format!("SLURM_ARRAY_TASK_STEP={step}, expected at least 1"));
    }
    let min = min.unwrap_or(0);
    if id < min || (id - min) % step != 0 {
        return Err(format!(
            "SLURM_ARRAY_TASK_ID={id} is not in the array {min}-{}:{step}",
            max.map_or("?".to_string(), |m| m.to_string())
        ));
    }
    let k0 = (id - min) / step;
    let from_range = max.map(|max| (max - min) / step + 1);
    let n = match (count, from_range) {
        (Some(c), Some(r)) if c != r => {
            return Err(format!(
                "SLURM_ARRAY_TASK_COUNT={c} but the array {min}-{}:{step} has {r} tasks: the \
                 array is not one range (like --array=0-3); set {COUNT_ENV} (then the task id \
                 is the 0-based shard index) or give --shard K/N per task",
                max.unwrap_or(min)
            ))
        }
        (Some(c), _) => c,
        (None, Some(r)) => r,
        (None, None) => {
            return Err(format!(
                "SLURM_ARRAY_TASK_ID={id} is set but neither SLURM_ARRAY_TASK_COUNT nor \
                 SLURM_ARRAY_TASK_MAX: pass --shard-count N or set {COUNT_ENV}"
            ))
        }
    };
    Ok((k0, n))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |name| {
            pairs
                .iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| v.to_string())
        }
    }

    fn shard(k: u32, n: u32) -> Shard {
        Shard { k, n }
    }

    #[test]
    fn slurm_ranges() {
        let e = [
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "3"),
        ];
        assert_eq!(from_env(env(&e), None), Ok(shard(3, 4)));
        // 1-based arrays and steps.
        let e = [
            ("SLURM_ARRAY_TASK_ID", "1"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_MAX", "8"),
        ];
        assert_eq!(from_env(env(&e), None), Ok(shard(1, 8)));
        let e = [
            ("SLURM_ARRAY_TASK_ID", "20"),
            ("SLURM_ARRAY_TASK_MIN", "10"),
            ("SLURM_ARRAY_TASK_MAX", "40"),
            ("SLURM_ARRAY_TASK_STEP", "10"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ];
        assert_eq!(from_env(env(&e), None), Ok(shard(2, 4)));
        // Count only.
        let e = [
            ("SLURM_ARRAY_TASK_ID", "0"),
            ("SLURM_ARRAY_TASK_COUNT", "2"),
        ];
        assert_eq!(from_env(env(&e), None), Ok(shard(1, 2)));
        // A re-run of index 2 alone (`sbatch --array=2`) with the count given: shard 3/4.
        let e = [
            ("SLURM_ARRAY_TASK_ID", "2"),
            ("SLURM_ARRAY_TASK_COUNT", "1"),
            ("SLURM_ARRAY_TASK_MIN", "2"),
            ("SLURM_ARRAY_TASK_MAX", "2"),
            (COUNT_ENV, "4"),
        ];
        assert_eq!(from_env(env(&e), None), Ok(shard(3, 4)));
    }

    #[test]
    fn slurm_inconsistencies_are_refused() {
        let e = [
            ("SLURM_ARRAY_TASK_ID", "7"),
            ("SLURM_ARRAY_TASK_COUNT", "5"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "7"),
        ];
        let err = from_env(env(&e), None).unwrap_err();
        assert!(err.contains("is not one range"), "{err}");
        let e = [("SLURM_ARRAY_TASK_ID", "3")];
        let err = from_env(env(&e), None).unwrap_err();
        assert!(err.contains("pass --shard-count N"), "{err}");
        let e = [("SLURM_ARRAY_TASK_ID", "x3")];
        assert_eq!(
            from_env(env(&e), None).unwrap_err(),
            "SLURM_ARRAY_TASK_ID=\"x3\" is not a whole number"
        );
        let e = [("SLURM_ARRAY_TASK_ID", "4")];
        let err = from_env(env(&e), Some(4)).unwrap_err();
        assert!(err.contains("outside 0..4"), "{err}");
        let e = [
            ("SLURM_ARRAY_TASK_ID", "4"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ];
        let err = from_env(env(&e), None).unwrap_err();
        assert!(err.contains("outside 0..4"), "{err}");
    }

    #[test]
    fn kubernetes_needs_the_count() {
        let e = [("JOB_COMPLETION_INDEX", "3")];
        assert_eq!(from_env(env(&e), Some(4)), Ok(shard(4, 4)));
        let e2 = [("JOB_COMPLETION_INDEX", "0"), (COUNT_ENV, "16")];
        assert_eq!(from_env(env(&e2), None), Ok(shard(1, 16)));
        let err = from_env(env(&e), None).unwrap_err();
        assert!(
            err.contains("pass --shard-count N or set GAZELINE_SHARD_COUNT"),
            "{err}"
        );
        let err = from_env(env(&e), Some(3)).unwrap_err();
        assert!(err.contains("outside 0..3"), "{err}");
        let err = from_env(env(&e2), Some(8)).unwrap_err();
        assert!(
            err.contains("--shard-count 8 but GAZELINE_SHARD_COUNT=16"),
            "{err}"
        );
    }

    #[test]
    fn no_engine_or_two_engines() {
        let err = from_env(env(&[]), None).unwrap_err();
        assert!(err.starts_with("no array task in the environment"), "{err}");
        let e = [("SLURM_ARRAY_TASK_ID", "0"), ("JOB_COMPLETION_INDEX", "0")];
        assert!(from_env(env(&e), Some(1)).unwrap_err().contains("both"));
    }

    #[test]
    fn the_argument_parses() {
        assert_eq!("auto".parse::<ShardArg>(), Ok(ShardArg::Auto));
        assert_eq!("2/4".parse::<ShardArg>(), Ok(ShardArg::Fixed(shard(2, 4))));
        assert!("5/4".parse::<ShardArg>().unwrap_err().contains("auto"));
    }
}
