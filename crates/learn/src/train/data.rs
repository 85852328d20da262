//! Episodes in memory, ready for the networks: 64x64 global images and foveated crops as RGB8,
//! gaze in normalized coordinates, state and action. Read from an ingested dataset folder
//! (frames decoded here) or from training shards (global images already made at export).

use std::fs::File;
use std::path::{Path, PathBuf};

use arrow::array::{
    Array, BinaryArray, BooleanArray, FixedSizeBinaryArray, FixedSizeListArray, Float32Array,
    Int16Array, StringArray,
};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rayon::prelude::*;

use gazeline_base::error::{Error, IoContext, Result};
use gazeline_export::images::{decode_rgb8, global_image, GLOBAL_BYTES, GLOBAL_SIDE_PX};
use gazeline_export::shards::{self, col};
use gazeline_formats::dataset::{self, Split};
use gazeline_formats::{frame_table, mcap};
use gazeline_session::annotations::{Annotations, SceneFacts};

/// One frame's (global, foveated) images, left then right.
type FrameImages = ([Vec<u8>; 2], [Vec<u8>; 2]);

/// Side of the foveated crop.
pub const FOVEA_SIDE_PX: u32 = 64;

/// One episode as the trainer and the analysis use it.
#[derive(Debug, Clone)]
pub struct TrainEpisode {
    pub id: String,
    pub split: Option<Split>,
    pub fps: u32,
    pub frame_size: [u32; 2],
    /// Per frame, left then right: 64x64 RGB8 (HWC).
    pub global: Vec<[Vec<u8>; 2]>,
    /// Per frame, left then right: the 64x64 crop centred on the human gaze (RGB8, HWC); empty
    /// unless asked for.
    pub fovea: Vec<[Vec<u8>; 2]>,
    /// Human gaze in pixels of the stored left frame; `None` when invalid.
    pub gaze_px: Vec<Option<[f32; 2]>>,
    pub state: Vec<[f32; 10]>,
    pub action: Vec<[f32; 10]>,
    pub action_is_pad: Vec<bool>,
    pub subtask_index: Vec<Option<u8>>,
    pub subtask_names: Vec<String>,
    /// Per frame, left then right: the stored JPEG/PNG bytes; empty unless asked for.
    pub encoded: Vec<[Vec<u8>; 2]>,
    /// Scene facts from the session's annotations (plates), when the dataset has them.
    pub scene: Option<SceneFacts>,
    /// The Parquet file's sha256 (provenance of a trained model).
    pub sha256: String,
}

impl TrainEpisode {
    pub fn len(&self) -> usize {
        self.global.len()
    }
    pub fn is_empty(&self) -> bool {
        self.global.is_empty()
    }

    /// The subtask frame `t` is labelled with, if any.
    pub fn subtask_name(&self, t: usize) -> Option<&str> {
        let k = (*self.subtask_index.get(t)?)? as usize;
        self.subtask_names.get(k).map(String::as_str)
    }

    /// The frames labelled with a subtask, by name (from the per-frame labels).
    pub fn segment(&self, name: &str) -> Option<std::ops::Range<usize>> {
        let k = self.subtask_names.iter().position(|n| n == name)? as u8;
        let first = self.subtask_index.iter().position(|s| *s == Some(k))?;
        let last = self.subtask_index.iter().rposition(|s| *s == Some(k))?;
        Some(first..last + 1)
    }
}

/// What to load besides the global images.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// Make the foveated crops (the policy's input).
    pub fovea: bool,
    /// Keep the stored JPEG/PNG bytes (the analysis logs and draws them).
    pub encoded: bool,
}

/// The input folder's kind.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Source {
    Dataset(PathBuf),
    Shards(PathBuf),
}

impl Source {
    pub fn detect(path: &Path) -> Result<Source> {
        if path.join(dataset::MANIFEST_FILE).is_file() {
            Ok(Source::Dataset(path.to_path_buf()))
        } else if path.join(shards::MANIFEST_FILE).is_file() {
            Ok(Source::Shards(path.to_path_buf()))
        } else {
            Err(Error::invalid(
                path,
                format!(
                    "neither a dataset ({}) nor training shards ({}); make one with `gazeline ingest` or `gazeline export --format shards`",
                    dataset::MANIFEST_FILE,
                    shards::MANIFEST_FILE
                ),
            ))
        }
    }

    pub fn path(&self) -> &Path {
        match self {
            Source::Dataset(p) | Source::Shards(p) => p,
        }
    }
}

/// Loads every episode of `source` (both splits), in the dataset's episode order.
pub fn load(source: &Source, opts: LoadOptions) -> Result<Vec<TrainEpisode>> {
    match source {
        Source::Dataset(dir) => load_dataset(dir, opts, None),
        Source::Shards(dir) => load_shards(dir, opts),
    }
}

/// Loads the named episodes (all when `ids` is `None`) of a dataset folder.
pub fn load_dataset(
    dir: &Path,
    opts: LoadOptions,
    ids: Option<&[String]>,
) -> Result<Vec<TrainEpisode>> {
    let mut entries = dataset::load_episode_entries(dir)?;
    if let Some(ids) = ids {
        for id in ids {
            if !entries.iter().any(|e| &e.id == id) {
                return Err(Error::invalid(
                    dir,
                    format!("no episode {id:?} in this dataset"),
                ));
            }
        }
        entries.retain(|e| ids.contains(&e.id));
    }
    entries
        .par_iter()
        .map(|entry| {
            let parquet = dir.join(&entry.parquet);
            let table = frame_table::read_episode(&parquet)?;
            let (sha256, _) = dataset::sha256_file(&parquet)?;
            let mcap = dir.join(&entry.mcap);
            let scene = match gazeline_formats::mcap::records::read_attachment(
                &mcap,
                mcap::ATTACHMENT_ANNOTATIONS_TOML,
            )? {
                Some(bytes) => {
                    let text = String::from_utf8_lossy(&bytes);
                    toml::from_str::<Annotations>(&text)
                        .map_err(|e| {
                            Error::invalid(&mcap, format!("annotations.toml attachment: {e}"))
                        })?
                        .scene
                }
                None => None,
            };
            let meta = &table.meta;
            let (w, h) = (meta.width_px, meta.height_px);
            let frames = &table.frames;
            let decoded: Vec<FrameImages> = frames
                .iter()
                .map(|f| {
                    let mut global: [Vec<u8>; 2] = Default::default();
                    let mut fovea: [Vec<u8>; 2] = Default::default();
                    for (eye, bytes) in [&f.image_left, &f.image_right].into_iter().enumerate() {
                        let img = decode_rgb8(bytes, w, h).map_err(|e| {
                            Error::invalid(&parquet, format!("frame {}: {e}", f.frame_index))
                        })?;
                        global[eye] = global_image(&img);
                        if opts.fovea {
                            let gaze = if eye == 1 {
                                f.gaze_right_px.or(f.gaze_left_px)
                            } else {
                                f.gaze_left_px
                            };
                            fovea[eye] = crop(&img, gaze);
                        }
                    }
                    Ok((global, fovea))
                })
                .collect::<Result<_>>()?;
            let (global, fovea): (Vec<_>, Vec<_>) = decoded.into_iter().unzip();
            Ok(TrainEpisode {
                id: entry.id.clone(),
                split: entry.split,
                fps: meta.fps,
                frame_size: [w, h],
                global,
                fovea: if opts.fovea { fovea } else { Vec::new() },
                encoded: if opts.encoded {
                    frames
                        .iter()
                        .map(|f| [f.image_left.clone(), f.image_right.clone()])
                        .collect()
                } else {
                    Vec::new()
                },
                gaze_px: frames.iter().map(|f| f.gaze_left_px).collect(),
                state: frames.iter().map(|f| f.state).collect(),
                action: frames.iter().map(|f| f.action).collect(),
                action_is_pad: frames.iter().map(|f| f.action_is_pad).collect(),
                subtask_index: frames.iter().map(|f| f.subtask_index).collect(),
                subtask_names: meta.subtask_names.clone(),
                scene,
                sha256,
            })
        })
        .collect()
}

/// Gives an episode a gaze model's gaze in place of the recorded one and crops its foveae
/// there (both eyes at that left-image point, as the closed loop crops at the model's gaze):
/// a policy then trains on the inputs it gets when it acts. Needs the stored frames
/// ([`LoadOptions::encoded`]); `source` is named in the errors.
pub fn refoveate(ep: &mut TrainEpisode, gaze_px: &[[f32; 2]], source: &Path) -> Result<()> {
    if gaze_px.len() != ep.len() || ep.encoded.len() != ep.len() {
        return Err(Error::invalid(
            source,
            format!(
                "episode {}: {} gaze points and {} stored frames for {} frames",
                ep.id,
                gaze_px.len(),
                ep.encoded.len(),
                ep.len()
            ),
        ));
    }
    let [w, h] = ep.frame_size;
    let fovea = ep
        .encoded
        .par_iter()
        .zip(gaze_px)
        .enumerate()
        .map(|(t, (frames, &g))| {
            let mut crops: [Vec<u8>; 2] = Default::default();
            for (eye, bytes) in frames.iter().enumerate() {
                let img = decode_rgb8(bytes, w, h).map_err(|e| {
                    Error::invalid(source, format!("episode {} frame {t}: {e}", ep.id))
                })?;
                crops[eye] = crop(&img, Some(g));
            }
            Ok(crops)
        })
        .collect::<Result<Vec<_>>>()?;
    ep.fovea = fovea;
    ep.gaze_px = gaze_px.iter().map(|&g| Some(g)).collect();
    Ok(())
}

/// A `FOVEA_SIDE_PX` square crop centred on `gaze` (rounded to whole pixels, shifted to stay
/// inside the frame); the frame centre when the gaze is invalid.
pub fn crop(img: &image::RgbImage, gaze: Option<[f32; 2]>) -> Vec<u8> {
    let side = FOVEA_SIDE_PX;
    let (w, h) = img.dimensions();
    let [gx, gy] = gaze.unwrap_or([w as f32 / 2.0, h as f32 / 2.0]);
    let start = |g: f32, extent: u32| -> u32 {
        let s = g.round() as i64 - i64::from(side / 2);
        s.clamp(0, i64::from(extent.saturating_sub(side))) as u32
    };
    let (x0, y0) = (start(gx, w), start(gy, h));
    let mut out = Vec::with_capacity((side * side * 3) as usize);
    for y in y0..y0 + side {
        for x in x0..x0 + side {
            // Frames smaller than the crop repeat their edge pixels.
            let p = img
                .get_pixel(x.min(w.saturating_sub(1)), y.min(h.saturating_sub(1)))
                .0;
            out.extend_from_slice(&p);
        }
    }
    out
}

fn load_shards(dir: &Path, opts: LoadOptions) -> Result<Vec<TrainEpisode>> {
    let manifest_path = dir.join(shards::MANIFEST_FILE);
    let manifest = shards::read_manifest(&manifest_path)?;
    let mut out = Vec::new();
    for shard in &manifest.shards {
        let rel = &shard.path;
        let split = match shard.split.as_str() {
            "train" => Some(Split::Train),
            "val" => Some(Split::Val),
            // `Some(..)`: the message's wording from when the split could be missing.
            other => {
                return Err(Error::invalid(
                    &manifest_path,
                    format!(
                        "shard {rel}: split {:?}, expected \"train\" or \"val\"",
                        Some(other)
                    ),
                ))
            }
        };
        out.extend(read_shard(&dir.join(rel), split, &shard.sha256, opts)?);
    }
    Ok(out)
}

/// The columns of one shard batch that training reads.
struct ShardColumns<'a> {
    ids: &'a StringArray,
    state: &'a FixedSizeListArray,
    action: &'a FixedSizeListArray,
    pad: &'a BooleanArray,
    gaze: &'a FixedSizeListArray,
    subtask: &'a Int16Array,
    global: [&'a FixedSizeBinaryArray; 2],
    image: [&'a BinaryArray; 2],
}

impl<'a> ShardColumns<'a> {
    fn of(batch: &'a arrow::record_batch::RecordBatch, path: &Path) -> Result<ShardColumns<'a>> {
        fn typed<'b, T: 'static>(
            batch: &'b arrow::record_batch::RecordBatch,
            path: &Path,
            name: &str,
        ) -> Result<&'b T> {
            batch
                .column_by_name(name)
                .ok_or_else(|| Error::invalid(path, format!("missing column {name}")))?
                .as_any()
                .downcast_ref::<T>()
                .ok_or_else(|| {
                    Error::invalid(path, format!("column {name} has an unexpected type"))
                })
        }
        Ok(ShardColumns {
            ids: typed(batch, path, col::EPISODE_ID)?,
            state: typed(batch, path, col::STATE)?,
            action: typed(batch, path, col::ACTION)?,
            pad: typed(batch, path, col::ACTION_IS_PAD)?,
            gaze: typed(batch, path, col::GAZE_LEFT_PX)?,
            subtask: typed(batch, path, col::SUBTASK_INDEX)?,
            global: [
                typed(batch, path, col::GLOBAL_LEFT)?,
                typed(batch, path, col::GLOBAL_RIGHT)?,
            ],
            image: [
                typed(batch, path, col::IMAGE_LEFT)?,
                typed(batch, path, col::IMAGE_RIGHT)?,
            ],
        })
    }
}

/// Row `row` of a float32 list column, `n` values long.
fn vec_at(path: &Path, a: &FixedSizeListArray, row: usize, n: usize) -> Result<Vec<f32>> {
    let v = a.value(row);
    let f = v
        .as_any()
        .downcast_ref::<Float32Array>()
        .ok_or_else(|| Error::invalid(path, "list of non-float32"))?;
    if f.len() != n {
        return Err(Error::invalid(
            path,
            format!("row {row}: {} values, expected {n}", f.len()),
        ));
    }
    Ok(f.values().to_vec())
}

fn read_shard(
    path: &Path,
    split: Option<Split>,
    sha: &str,
    opts: LoadOptions,
) -> Result<Vec<TrainEpisode>> {
    let bad = |m: String| Error::invalid(path, m);
    let builder = ParquetRecordBatchReaderBuilder::try_new(File::open(path).at(path)?)
        .map_err(|e| bad(format!("not a readable Parquet file: {e}")))?;
    let header = shards::ShardHeader::from_metadata(path, builder.schema().metadata())?;
    let frame_size = [header.width_px, header.height_px];
    let reader = builder
        .build()
        .map_err(|e| bad(format!("reading Parquet: {e}")))?;
    let mut out: Vec<TrainEpisode> = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| bad(format!("reading Parquet: {e}")))?;
        let cols = ShardColumns::of(&batch, path)?;
        for row in 0..batch.num_rows() {
            let id = cols.ids.value(row);
            if out.last().map(|e| e.id.as_str()) != Some(id) {
                out.push(TrainEpisode {
                    id: id.to_string(),
                    split,
                    fps: header.fps,
                    frame_size,
                    global: Vec::new(),
                    fovea: Vec::new(),
                    encoded: Vec::new(),
                    gaze_px: Vec::new(),
                    state: Vec::new(),
                    action: Vec::new(),
                    action_is_pad: Vec::new(),
                    subtask_index: Vec::new(),
                    subtask_names: header.subtask_names.clone(),
                    scene: None,
                    sha256: sha.to_string(),
                });
            }
            let ep = out.last_mut().ok_or_else(|| bad("no episode".into()))?;
            push_row(ep, &cols, row, path, opts)?;
        }
    }
    Ok(out)
}

/// Append row `row` of a shard batch to its episode.
fn push_row(
    ep: &mut TrainEpisode,
    cols: &ShardColumns,
    row: usize,
    path: &Path,
    opts: LoadOptions,
) -> Result<()> {
    let bad = |m: String| Error::invalid(path, m);
    let arr10 = |a: &FixedSizeListArray| -> Result<[f32; 10]> {
        let v = vec_at(path, a, row, 10)?;
        let mut o = [0f32; 10];
        o.copy_from_slice(&v);
        Ok(o)
    };
    ep.state.push(arr10(cols.state)?);
    ep.action.push(arr10(cols.action)?);
    ep.action_is_pad.push(cols.pad.value(row));
    let gaze_px = if cols.gaze.is_null(row) {
        None
    } else {
        let v = vec_at(path, cols.gaze, row, 2)?;
        Some([v[0], v[1]])
    };
    ep.gaze_px.push(gaze_px);
    ep.subtask_index.push(if cols.subtask.is_null(row) {
        None
    } else {
        Some(cols.subtask.value(row) as u8)
    });
    let g = cols.global.map(|a| a.value(row).to_vec());
    if g.iter().any(|b| b.len() != GLOBAL_BYTES) {
        return Err(bad(format!(
            "row {row}: global image is not {GLOBAL_SIDE_PX}x{GLOBAL_SIDE_PX} RGB8"
        )));
    }
    ep.global.push(g);
    let [il, ir] = cols.image.map(|a| a.value(row));
    if opts.fovea {
        let mut crops: [Vec<u8>; 2] = Default::default();
        for (eye, bytes) in [il, ir].into_iter().enumerate() {
            let img = decode_rgb8(bytes, ep.frame_size[0], ep.frame_size[1])
                .map_err(|e| bad(format!("row {row}: {e}")))?;
            crops[eye] = crop(&img, gaze_px);
        }
        ep.fovea.push(crops);
    }
    if opts.encoded {
        ep.encoded.push([il.to_vec(), ir.to_vec()]);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_with_a_malformed_manifest_name_it() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join(shards::MANIFEST_FILE);
        std::fs::write(
            &path,
            "{\n  \"format\": \"gazeline-shards/1\",\n  \"shards\": []\n}\n",
        )
        .unwrap();
        let source = Source::detect(tmp.path()).unwrap();
        assert_eq!(source, Source::Shards(tmp.path().to_path_buf()));
        let err = load(&source, LoadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with(&format!("{}:", path.display())) && err.contains("missing field"),
            "{err}"
        );
    }
}
