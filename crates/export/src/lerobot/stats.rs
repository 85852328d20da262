//! The statistics LeRobot needs of every feature: exact per episode and over all episodes,
//! numeric values by each feature's rule (padding and invalid gaze left out), images per
//! channel, and their JSON form in `stats.json` and `episodes_stats.jsonl`. Its own file
//! because the rules and the shapes are what LeRobot's normalizers read, and `merge` writes
//! the same JSON.

use serde_json::{json, Value};

use super::features::{Feature, Kind, Source};
use super::rows::{numeric, RowContext};
use crate::stats::{ExactStats, PixelStats};
use crate::{LoadedEpisode, Ordered};
use gazeline_base::error::{Error, Result};
use gazeline_base::stats::FeatureStats;

/// Statistics of one feature: numeric values or image pixels.
#[derive(Debug, Clone)]
pub(super) enum Acc {
    Numeric(ExactStats),
    Pixels(PixelStats),
    /// Language columns: LeRobot keeps no statistics of them.
    None,
}

impl Acc {
    pub(super) fn new(f: &Feature) -> Acc {
        match f.kind {
            Kind::Image | Kind::Video => Acc::Pixels(PixelStats::default()),
            Kind::Language { .. } => Acc::None,
            Kind::Vector(n) => Acc::Numeric(ExactStats::new(n)),
            _ => Acc::Numeric(ExactStats::new(1)),
        }
    }

    pub(super) fn absorb(&mut self, other: &Acc) {
        match (self, other) {
            (Acc::Numeric(a), Acc::Numeric(b)) => a.absorb(b),
            (Acc::Pixels(a), Acc::Pixels(b)) => a.absorb(b),
            _ => {}
        }
    }

    pub(super) fn finish(&self) -> Option<FeatureStats> {
        match self {
            Acc::Numeric(a) => a.finish(),
            Acc::Pixels(p) => p.finish(),
            Acc::None => None,
        }
    }
}

/// One episode's statistics for every feature. A feature whose rule selects no frame of the
/// episode (no valid gaze at all) gets the statistics of the values written instead, so that
/// every episode has every feature (LeRobot v2.1 aggregates per episode).
pub(super) fn episode_stats(
    features: &[Feature],
    loaded: &LoadedEpisode,
    ctx: &RowContext,
) -> Result<Vec<Acc>> {
    let mut out = Vec::with_capacity(features.len());
    for f in features {
        let mut acc = Acc::new(f);
        match &mut acc {
            Acc::None => {}
            Acc::Pixels(p) => {
                let eye = usize::from(f.source == Source::ImageRight);
                for imgs in &loaded.images {
                    p.absorb(&imgs[eye].stats);
                }
            }
            Acc::Numeric(s) => {
                let mut all = ExactStats::new(match f.kind {
                    Kind::Vector(n) => n,
                    _ => 1,
                });
                for (row, frame) in ctx.frames.iter().enumerate() {
                    let (values, selected) = numeric(f.source, frame, ctx, row);
                    let bad = |d: usize| {
                        Error::invalid(
                            &loaded.parquet_path,
                            format!(
                                "row {row}: `{}` dimension {d} is not a finite number",
                                f.key
                            ),
                        )
                    };
                    all.push(&values).map_err(bad)?;
                    if selected {
                        s.push(&values).map_err(bad)?;
                    }
                }
                if s.count() == 0 {
                    *s = all;
                }
            }
        }
        out.push(acc);
    }
    Ok(out)
}

/// LeRobot's JSON form of one feature's statistics: vectors per dimension, scalars `[x]`,
/// images `(3, 1, 1)` nested lists, `count` `[n]`; quantiles only when asked (v3).
pub(crate) fn stats_json(s: &FeatureStats, image: bool, quantiles: bool) -> Value {
    let shape = |v: &[f64]| -> Value {
        if image {
            json!(v.iter().map(|x| json!([[x]])).collect::<Vec<_>>())
        } else {
            json!(v)
        }
    };
    let mut out = Ordered::default();
    out.push("min", shape(&s.min));
    out.push("max", shape(&s.max));
    out.push("mean", shape(&s.mean));
    out.push("std", shape(&s.std));
    out.push("count", json!([s.count]));
    if quantiles {
        for (name, v) in [
            ("q01", &s.q01),
            ("q10", &s.q10),
            ("q50", &s.q50),
            ("q90", &s.q90),
            ("q99", &s.q99),
        ] {
            out.push(name, shape(v));
        }
    }
    json!(out)
}

pub(super) fn stats_map(features: &[Feature], accs: &[Acc], quantiles: bool) -> Ordered<Value> {
    let mut out = Ordered::default();
    for (f, acc) in features.iter().zip(accs) {
        if let Some(s) = acc.finish() {
            out.push(f.key, stats_json(&s, f.kind.is_camera(), quantiles));
        }
    }
    out
}
