//! Reading a frame table back: the schema checked column by column, the header parsed, and
//! every row checked as it becomes a [`Frame`] ([`BatchArrays`]), with errors that name the
//! file, the column and the row. Other writers' files come through here too.

use std::fs::File;
use std::path::Path;

use arrow::array::{
    Array, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int16Array,
    Int32Array, Int64Array, StringArray,
};
use arrow::datatypes::{DataType, Schema};
use arrow::record_batch::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ProjectionMask;

use super::schema::{frame_schema, type_name, COLUMNS};
use super::{col, FrameTableMeta, FRAME_TABLE_FORMAT, GAZELINE_METADATA_KEY, STATE_DIM};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_session::episode::{Episode, Frame, STATE_NAMES};

/// A frame table read back: the header and the frames, checked against the schema.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeTable {
    pub meta: FrameTableMeta,
    /// In row order, `frame_index` = position. With [`Images::Skip`] the image bytes are empty.
    pub frames: Vec<Frame>,
}

impl EpisodeTable {
    /// The episode as it was written (only exact when the images were read).
    pub fn into_episode(self) -> Episode {
        let meta = self.meta;
        Episode {
            id: meta.episode_id,
            session_id: meta.session_id,
            task: meta.task,
            instruction: meta.instruction,
            fps: meta.fps,
            width_px: meta.width_px,
            height_px: meta.height_px,
            image_encoding: meta.image_encoding,
            has_right_gaze: meta.has_right_gaze,
            subtask_names: meta.subtask_names,
            subtasks: meta.subtasks,
            t0_session_s: meta.t0_session_s,
            frames: self.frames,
        }
    }
}

/// Whether [`read_episode_with`] loads the image columns (statistics and exports of the
/// numeric columns skip them and read a small fraction of the file).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Images {
    Load,
    Skip,
}

/// Read a frame table written by [`write_episode`](super::write_episode), images included.
pub fn read_episode(path: &Path) -> Result<EpisodeTable> {
    read_episode_with(path, Images::Load)
}

/// Only the header of a frame table (reads the footer, not the rows).
pub fn read_episode_meta(path: &Path) -> Result<FrameTableMeta> {
    let builder = open_builder(path)?;
    check_schema(path, builder.schema())?;
    parse_meta(path, builder.schema())
}

/// Read a frame table, validating the schema (every column present with its type) and the
/// rows (contiguous frame_index, timestamp = frame_index / fps, no nulls where not allowed,
/// subtask name = subtask_names[subtask_index]). Errors name the file, the column and the row.
pub fn read_episode_with(path: &Path, images: Images) -> Result<EpisodeTable> {
    let builder = open_builder(path)?;
    let file_schema = builder.schema().clone();
    check_schema(path, &file_schema)?;
    let meta = parse_meta(path, &file_schema)?;

    let wanted: Vec<usize> = COLUMNS
        .iter()
        .filter(|c| images == Images::Load || !is_image(c.name))
        .filter_map(|c| file_schema.index_of(c.name).ok())
        .collect();
    let mask = ProjectionMask::roots(builder.parquet_schema(), wanted);
    let reader = builder
        .with_projection(mask)
        .build()
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;

    let mut frames = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;
        read_batch(path, &meta, &batch, images, &mut frames)?;
    }
    Ok(EpisodeTable { meta, frames })
}

fn is_image(name: &str) -> bool {
    name == col::IMAGE_LEFT || name == col::IMAGE_RIGHT
}

pub(super) fn open_builder(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let file = File::open(path).at(path)?;
    ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| Error::invalid(path, format!("not a readable Parquet file: {e}")))
}

/// Every column of [`frame_schema`] must be present with its type (the name of a list's item
/// field is not compared: other writers call it `element`). Extra columns are ignored.
fn check_schema(path: &Path, file_schema: &Schema) -> Result<()> {
    for expected in frame_schema().fields() {
        let Ok(found) = file_schema.field_with_name(expected.name()) else {
            return Err(Error::invalid(
                path,
                format!(
                    "column `{}`: missing, expected {}",
                    expected.name(),
                    type_name(expected.data_type())
                ),
            ));
        };
        if !same_type(expected.data_type(), found.data_type()) {
            return Err(Error::invalid(
                path,
                format!(
                    "column `{}`: type {}, expected {}",
                    expected.name(),
                    type_name(found.data_type()),
                    type_name(expected.data_type())
                ),
            ));
        }
    }
    Ok(())
}

fn same_type(expected: &DataType, found: &DataType) -> bool {
    match (expected, found) {
        (DataType::FixedSizeList(e, n), DataType::FixedSizeList(f, m)) => {
            n == m && same_type(e.data_type(), f.data_type())
        }
        _ => expected == found,
    }
}

fn parse_meta(path: &Path, file_schema: &Schema) -> Result<FrameTableMeta> {
    let Some(json) = file_schema.metadata().get(GAZELINE_METADATA_KEY) else {
        return Err(Error::invalid(
            path,
            format!(
                "schema metadata `{GAZELINE_METADATA_KEY}`: missing; not a gazeline frame table"
            ),
        ));
    };
    let meta: FrameTableMeta = serde_json::from_str(json).map_err(|e| {
        Error::invalid(
            path,
            format!("schema metadata `{GAZELINE_METADATA_KEY}`: {e}"),
        )
    })?;
    let bad = |field: &str, message: String| {
        Error::invalid(
            path,
            format!("schema metadata `{GAZELINE_METADATA_KEY}`.{field}: {message}"),
        )
    };
    if meta.format != FRAME_TABLE_FORMAT {
        return Err(bad(
            "format",
            format!("`{}`, expected `{FRAME_TABLE_FORMAT}`", meta.format),
        ));
    }
    if meta.fps == 0 {
        return Err(bad("fps", "0, expected > 0".into()));
    }
    if meta.state_names != STATE_NAMES {
        return Err(bad(
            "state_names",
            format!("{:?}, expected {:?}", meta.state_names, STATE_NAMES),
        ));
    }
    Ok(meta)
}

/// Typed access to one batch's columns, with errors that name the file and the column.
struct Columns<'a> {
    path: &'a Path,
    batch: &'a RecordBatch,
}

impl<'a> Columns<'a> {
    fn get<T: Array + 'static>(&self, name: &str) -> Result<&'a T> {
        let array = self
            .batch
            .column_by_name(name)
            .ok_or_else(|| Error::invalid(self.path, format!("column `{name}`: missing")))?;
        array.as_any().downcast_ref::<T>().ok_or_else(|| {
            Error::invalid(
                self.path,
                format!("column `{name}`: type {}", type_name(array.data_type())),
            )
        })
    }

    fn err(&self, name: &str, row: usize, message: impl std::fmt::Display) -> Error {
        Error::invalid(self.path, format!("column `{name}`, row {row}: {message}"))
    }

    fn required(&self, name: &str, array: &dyn Array, i: usize, row: usize) -> Result<()> {
        if array.is_null(i) {
            Err(self.err(name, row, "null, expected a value"))
        } else {
            Ok(())
        }
    }

    /// Row `i` of a `fixed_size_list<float32>[N]` column, `None` when null.
    fn vector<const N: usize>(&self, name: &str, i: usize, row: usize) -> Result<Option<[f32; N]>> {
        let list = self.get::<FixedSizeListArray>(name)?;
        if list.is_null(i) {
            return Ok(None);
        }
        let values = list
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(|| self.err(name, row, "items are not float32"))?;
        let start = list.value_offset(i) as usize;
        let mut out = [0.0f32; N];
        for (k, slot) in out.iter_mut().enumerate() {
            if values.is_null(start + k) {
                return Err(self.err(name, row, format!("item {k} is null")));
            }
            *slot = values.value(start + k);
        }
        Ok(Some(out))
    }
}

/// Append the rows of one batch to `frames`, each checked (see [`read_episode_with`]).
fn read_batch(
    path: &Path,
    meta: &FrameTableMeta,
    batch: &RecordBatch,
    images: Images,
    frames: &mut Vec<Frame>,
) -> Result<()> {
    let c = Columns { path, batch };
    let arrays = BatchArrays::get(&c, images)?;
    for i in 0..batch.num_rows() {
        let row = frames.len();
        frames.push(arrays.frame(&c, meta, i, row)?);
    }
    Ok(())
}

/// The typed columns of one batch, looked up once for all its rows.
struct BatchArrays<'a> {
    episode_id: &'a StringArray,
    frame_index: &'a Int64Array,
    timestamp: &'a Float64Array,
    /// `None` with [`Images::Skip`].
    images: Option<(&'a BinaryArray, &'a BinaryArray)>,
    action_is_pad: &'a BooleanArray,
    gaze_valid: &'a BooleanArray,
    gaze_right_valid: &'a BooleanArray,
    gaze_samples: &'a Int32Array,
    gaze_filled: &'a BooleanArray,
    subtask_index: &'a Int16Array,
    subtask: &'a StringArray,
    t_session: &'a Float64Array,
    camera_frame_index: &'a Int64Array,
    t_camera_device: &'a Float64Array,
    t_camera_session: &'a Float64Array,
    camera_frame_age: &'a Float64Array,
    camera_stale: &'a BooleanArray,
    state_age: &'a Float64Array,
    state_stale: &'a BooleanArray,
    state: &'a FixedSizeListArray,
    action: &'a FixedSizeListArray,
}

impl<'a> BatchArrays<'a> {
    /// Every column with its type; the first missing or mistyped one is the error.
    fn get(c: &Columns<'a>, images: Images) -> Result<BatchArrays<'a>> {
        Ok(BatchArrays {
            episode_id: c.get::<StringArray>(col::EPISODE_ID)?,
            frame_index: c.get::<Int64Array>(col::FRAME_INDEX)?,
            timestamp: c.get::<Float64Array>(col::TIMESTAMP)?,
            images: match images {
                Images::Load => Some((
                    c.get::<BinaryArray>(col::IMAGE_LEFT)?,
                    c.get::<BinaryArray>(col::IMAGE_RIGHT)?,
                )),
                Images::Skip => None,
            },
            action_is_pad: c.get::<BooleanArray>(col::ACTION_IS_PAD)?,
            gaze_valid: c.get::<BooleanArray>(col::GAZE_VALID)?,
            gaze_right_valid: c.get::<BooleanArray>(col::GAZE_RIGHT_VALID)?,
            gaze_samples: c.get::<Int32Array>(col::GAZE_SAMPLES)?,
            gaze_filled: c.get::<BooleanArray>(col::GAZE_FILLED)?,
            subtask_index: c.get::<Int16Array>(col::SUBTASK_INDEX)?,
            subtask: c.get::<StringArray>(col::SUBTASK)?,
            t_session: c.get::<Float64Array>(col::T_SESSION_S)?,
            camera_frame_index: c.get::<Int64Array>(col::CAMERA_FRAME_INDEX)?,
            t_camera_device: c.get::<Float64Array>(col::T_CAMERA_DEVICE_S)?,
            t_camera_session: c.get::<Float64Array>(col::T_CAMERA_SESSION_S)?,
            camera_frame_age: c.get::<Float64Array>(col::CAMERA_FRAME_AGE_S)?,
            camera_stale: c.get::<BooleanArray>(col::CAMERA_STALE)?,
            state_age: c.get::<Float64Array>(col::STATE_AGE_S)?,
            state_stale: c.get::<BooleanArray>(col::STATE_STALE)?,
            state: c.get::<FixedSizeListArray>(col::STATE)?,
            action: c.get::<FixedSizeListArray>(col::ACTION)?,
        })
    }

    /// Row `i` (frame `row` of the file) as a frame; the first failing check is the error.
    fn frame(&self, c: &Columns<'_>, meta: &FrameTableMeta, i: usize, row: usize) -> Result<Frame> {
        self.check_required(c, i, row)?;
        let index = self.check_grid_position(c, meta, i, row)?;
        let (image_left, image_right) = match self.images {
            Some((left, right)) => {
                c.required(col::IMAGE_LEFT, left, i, row)?;
                c.required(col::IMAGE_RIGHT, right, i, row)?;
                (left.value(i).to_vec(), right.value(i).to_vec())
            }
            None => (Vec::new(), Vec::new()),
        };
        let (gaze_left_px, gaze_right_px) = self.gaze(c, i, row)?;
        let subtask_index = self.subtask_label(c, meta, i, row)?;
        let gaze_samples = u32::try_from(self.gaze_samples.value(i)).map_err(|_| {
            c.err(
                col::GAZE_SAMPLES,
                row,
                format!("{}, expected >= 0", self.gaze_samples.value(i)),
            )
        })?;
        let camera_frame_index = u64::try_from(self.camera_frame_index.value(i)).map_err(|_| {
            c.err(
                col::CAMERA_FRAME_INDEX,
                row,
                format!("{}, expected >= 0", self.camera_frame_index.value(i)),
            )
        })?;
        let frame_index = u32::try_from(index)
            .map_err(|_| c.err(col::FRAME_INDEX, row, format!("{index}, exceeds u32")))?;
        Ok(Frame {
            frame_index,
            image_left,
            image_right,
            // Non-null was checked above.
            state: c
                .vector::<STATE_DIM>(col::STATE, i, row)?
                .unwrap_or_default(),
            action: c
                .vector::<STATE_DIM>(col::ACTION, i, row)?
                .unwrap_or_default(),
            action_is_pad: self.action_is_pad.value(i),
            gaze_left_px,
            gaze_right_px,
            gaze_samples,
            gaze_filled: self.gaze_filled.value(i),
            subtask_index,
            t_session_s: self.t_session.value(i),
            camera_frame_index,
            t_camera_device_s: self.t_camera_device.value(i),
            t_camera_session_s: self.t_camera_session.value(i),
            camera_frame_age_s: self.camera_frame_age.value(i),
            camera_stale: self.camera_stale.value(i),
            state_age_s: self.state_age.value(i),
            state_stale: self.state_stale.value(i),
        })
    }

    /// The columns that may not be null (the images are checked where they are read).
    fn check_required(&self, c: &Columns<'_>, i: usize, row: usize) -> Result<()> {
        let required: [(&str, &dyn Array); 18] = [
            (col::EPISODE_ID, self.episode_id),
            (col::FRAME_INDEX, self.frame_index),
            (col::TIMESTAMP, self.timestamp),
            (col::ACTION_IS_PAD, self.action_is_pad),
            (col::GAZE_VALID, self.gaze_valid),
            (col::GAZE_RIGHT_VALID, self.gaze_right_valid),
            (col::GAZE_SAMPLES, self.gaze_samples),
            (col::GAZE_FILLED, self.gaze_filled),
            (col::T_SESSION_S, self.t_session),
            (col::CAMERA_FRAME_INDEX, self.camera_frame_index),
            (col::T_CAMERA_DEVICE_S, self.t_camera_device),
            (col::T_CAMERA_SESSION_S, self.t_camera_session),
            (col::CAMERA_FRAME_AGE_S, self.camera_frame_age),
            (col::CAMERA_STALE, self.camera_stale),
            (col::STATE_AGE_S, self.state_age),
            (col::STATE_STALE, self.state_stale),
            (col::STATE, self.state),
            (col::ACTION, self.action),
        ];
        for (name, array) in required {
            c.required(name, array, i, row)?;
        }
        Ok(())
    }

    /// The row belongs to this episode at its place on the grid: the metadata's episode id,
    /// `frame_index` = row, `timestamp` = row / fps. Returns the frame index.
    fn check_grid_position(
        &self,
        c: &Columns<'_>,
        meta: &FrameTableMeta,
        i: usize,
        row: usize,
    ) -> Result<i64> {
        if self.episode_id.value(i) != meta.episode_id {
            return Err(c.err(
                col::EPISODE_ID,
                row,
                format!(
                    "`{}`, expected `{}` (the metadata's)",
                    self.episode_id.value(i),
                    meta.episode_id
                ),
            ));
        }
        let index = self.frame_index.value(i);
        if index != row as i64 {
            return Err(c.err(
                col::FRAME_INDEX,
                row,
                format!("{index}, expected {row} (contiguous from 0)"),
            ));
        }
        let expected_t = row as f64 / f64::from(meta.fps);
        if self.timestamp.value(i) != expected_t {
            return Err(c.err(
                col::TIMESTAMP,
                row,
                format!(
                    "{}, expected frame_index / fps = {expected_t}",
                    self.timestamp.value(i)
                ),
            ));
        }
        Ok(index)
    }

    /// Both gaze points, each present exactly when its validity flag says so.
    fn gaze(
        &self,
        c: &Columns<'_>,
        i: usize,
        row: usize,
    ) -> Result<(Option<[f32; 2]>, Option<[f32; 2]>)> {
        let gaze_left_px = c.vector::<2>(col::GAZE_LEFT_PX, i, row)?;
        let gaze_right_px = c.vector::<2>(col::GAZE_RIGHT_PX, i, row)?;
        if self.gaze_valid.value(i) != gaze_left_px.is_some() {
            return Err(c.err(
                col::GAZE_VALID,
                row,
                format!(
                    "{}, but gaze_left_px is {}",
                    self.gaze_valid.value(i),
                    null_word(gaze_left_px.is_some())
                ),
            ));
        }
        if self.gaze_right_valid.value(i) != gaze_right_px.is_some() {
            return Err(c.err(
                col::GAZE_RIGHT_VALID,
                row,
                format!(
                    "{}, but gaze_right_px is {}",
                    self.gaze_right_valid.value(i),
                    null_word(gaze_right_px.is_some())
                ),
            ));
        }
        Ok((gaze_left_px, gaze_right_px))
    }

    /// The subtask index, with the `subtask` name matching `subtask_names[subtask_index]`
    /// (both null for a frame outside every subtask).
    fn subtask_label(
        &self,
        c: &Columns<'_>,
        meta: &FrameTableMeta,
        i: usize,
        row: usize,
    ) -> Result<Option<u8>> {
        let (subtask_index, subtask) = (self.subtask_index, self.subtask);
        if subtask_index.is_null(i) {
            if !subtask.is_null(i) {
                return Err(c.err(col::SUBTASK, row, "set, but subtask_index is null"));
            }
            return Ok(None);
        }
        let value = subtask_index.value(i);
        let name = usize::try_from(value)
            .ok()
            .and_then(|k| meta.subtask_names.get(k))
            .ok_or_else(|| {
                c.err(
                    col::SUBTASK_INDEX,
                    row,
                    format!("{value}, expected 0..{}", meta.subtask_names.len()),
                )
            })?;
        if subtask.is_null(i) || subtask.value(i) != name {
            return Err(c.err(
                col::SUBTASK,
                row,
                format!("expected `{name}` = subtask_names[{value}]"),
            ));
        }
        // Checked against subtask_names above; the writer never has more than 256.
        Ok(Some(u8::try_from(value).map_err(|_| {
            c.err(
                col::SUBTASK_INDEX,
                row,
                format!("{value}, expected 0..=255"),
            )
        })?))
    }
}

fn null_word(present: bool) -> &'static str {
    if present {
        "set"
    } else {
        "null"
    }
}
