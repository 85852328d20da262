//! Writing a frame table: one episode to one Parquet file in [`WRITE_BATCH_ROWS`]-row batches,
//! zstd, one row group, the header under [`GAZELINE_METADATA_KEY`]; the same episode always
//! gives the same bytes.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    Int16Array, Int32Array, Int64Array, StringArray,
};
use arrow::buffer::NullBuffer;
use arrow::datatypes::SchemaRef;
use arrow::record_batch::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;

use super::schema::{frame_schema, vector_item_field};
use super::{col, FrameTableMeta, GAZELINE_METADATA_KEY, STATE_DIM};
use gazeline_base::error::{Error, IoContext, Result};
use gazeline_base::fsutil::write_atomic;
use gazeline_session::episode::{Episode, Frame};

/// Rows per Arrow batch while writing; the file still has one row group. Batching bounds the
/// 2 GiB offset limit of `binary` columns and the writer's peak memory.
const WRITE_BATCH_ROWS: usize = 256;
const ZSTD_LEVEL: i32 = 3;

/// Write `episode` to `path` (atomically): zstd, one row group, deterministic bytes.
/// Returns the file size in bytes.
pub fn write_episode(path: &Path, episode: &Episode) -> Result<u64> {
    check_writable(path, episode)?;
    let meta_json = serde_json::to_string(&FrameTableMeta::of_episode(episode))
        .map_err(|e| Error::invalid(path, format!("episode header does not serialize: {e}")))?;
    let schema = Arc::new(
        frame_schema()
            .as_ref()
            .clone()
            .with_metadata(HashMap::from([(
                GAZELINE_METADATA_KEY.to_string(),
                meta_json.clone(),
            )])),
    );
    let zstd = ZstdLevel::try_new(ZSTD_LEVEL)
        .map_err(|e| Error::invalid(path, format!("zstd level: {e}")))?;
    let mut props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(zstd))
        .set_max_row_group_row_count(None)
        .set_max_row_group_bytes(None)
        // Also a plain Parquet key, so tools that show only Parquet metadata (DuckDB's
        // parquet_kv_metadata) see the header; Arrow readers get it from the schema.
        .set_key_value_metadata(Some(vec![KeyValue::new(
            GAZELINE_METADATA_KEY.to_string(),
            meta_json,
        )]));
    for image in [col::IMAGE_LEFT, col::IMAGE_RIGHT] {
        // Already-compressed bytes: dictionaries and min/max statistics only cost space.
        props = props
            .set_column_dictionary_enabled(ColumnPath::from(image), false)
            .set_column_statistics_enabled(ColumnPath::from(image), EnabledStatistics::None);
    }
    let props = props.build();

    write_atomic(path, |w| {
        let parquet_err = |e: parquet::errors::ParquetError| {
            Error::invalid(path, format!("writing Parquet: {e}"))
        };
        let mut writer =
            ArrowWriter::try_new(w, schema.clone(), Some(props)).map_err(parquet_err)?;
        for frames in episode.frames.chunks(WRITE_BATCH_ROWS) {
            let batch = frames_batch(path, &schema, episode, frames)?;
            writer.write(&batch).map_err(parquet_err)?;
        }
        writer.close().map_err(parquet_err)?;
        Ok(())
    })?;
    Ok(std::fs::metadata(path).at(path)?.len())
}

/// The invariants of the table that an `Episode` cannot express in its types.
fn check_writable(path: &Path, episode: &Episode) -> Result<()> {
    if episode.frames.is_empty() {
        return Err(Error::invalid(
            path,
            format!("episode {} has no frames; nothing to write", episode.id),
        ));
    }
    if episode.fps == 0 {
        return Err(Error::invalid(path, "episode fps is 0, expected > 0"));
    }
    for (row, frame) in episode.frames.iter().enumerate() {
        if frame.frame_index as usize != row {
            return Err(Error::invalid(
                path,
                format!(
                    "frame {row} has frame_index {}, expected contiguous indices from 0",
                    frame.frame_index
                ),
            ));
        }
        if let Some(i) = frame.subtask_index {
            if usize::from(i) >= episode.subtask_names.len() {
                return Err(Error::invalid(
                    path,
                    format!(
                        "frame {row} has subtask_index {i}, but the task has {} subtask names",
                        episode.subtask_names.len()
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn frames_batch(
    path: &Path,
    schema: &SchemaRef,
    episode: &Episode,
    frames: &[Frame],
) -> Result<RecordBatch> {
    let fps = f64::from(episode.fps);
    let n = frames.len();
    let gaze_samples = frames
        .iter()
        .map(|f| {
            i32::try_from(f.gaze_samples).map_err(|_| {
                Error::invalid(
                    path,
                    format!(
                        "frame {}: gaze_samples {} exceeds int32",
                        f.frame_index, f.gaze_samples
                    ),
                )
            })
        })
        .collect::<Result<Vec<i32>>>()?;
    let camera_frame_index = frames
        .iter()
        .map(|f| {
            i64::try_from(f.camera_frame_index).map_err(|_| {
                Error::invalid(
                    path,
                    format!(
                        "frame {}: camera_frame_index {} exceeds int64",
                        f.frame_index, f.camera_frame_index
                    ),
                )
            })
        })
        .collect::<Result<Vec<i64>>>()?;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(std::iter::repeat_n(
            episode.id.as_str(),
            n,
        ))),
        Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| i64::from(f.frame_index)),
        )),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f64::from(f.frame_index) / fps),
        )),
        Arc::new(BinaryArray::from_iter_values(
            frames.iter().map(|f| f.image_left.as_slice()),
        )),
        Arc::new(BinaryArray::from_iter_values(
            frames.iter().map(|f| f.image_right.as_slice()),
        )),
        vector_array(frames.iter().map(|f| Some(f.state.as_slice())), STATE_DIM),
        vector_array(frames.iter().map(|f| Some(f.action.as_slice())), STATE_DIM),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.action_is_pad)),
        )),
        vector_array(
            frames
                .iter()
                .map(|f| f.gaze_left_px.as_ref().map(|g| g.as_slice())),
            2,
        ),
        vector_array(
            frames
                .iter()
                .map(|f| f.gaze_right_px.as_ref().map(|g| g.as_slice())),
            2,
        ),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.gaze_left_px.is_some())),
        )),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.gaze_right_px.is_some())),
        )),
        Arc::new(Int32Array::from(gaze_samples)),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.gaze_filled)),
        )),
        Arc::new(Int16Array::from_iter(
            frames.iter().map(|f| f.subtask_index.map(i16::from)),
        )),
        Arc::new(StringArray::from_iter(frames.iter().map(|f| {
            f.subtask_index
                .and_then(|i| episode.subtask_names.get(usize::from(i)))
                .map(String::as_str)
        }))),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_session_s),
        )),
        Arc::new(Int64Array::from(camera_frame_index)),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_camera_device_s),
        )),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_camera_session_s),
        )),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.camera_frame_age_s),
        )),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.camera_stale)),
        )),
        Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.state_age_s),
        )),
        Arc::new(BooleanArray::from_iter(
            frames.iter().map(|f| Some(f.state_stale)),
        )),
    ];
    RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| Error::invalid(path, format!("building the frame batch: {e}")))
}

/// A `fixed_size_list<float32>[len]` column; `None` rows are null (their slots hold zeros).
fn vector_array<'a>(rows: impl Iterator<Item = Option<&'a [f32]>>, len: usize) -> ArrayRef {
    let mut values = Vec::new();
    let mut valid = Vec::new();
    for row in rows {
        match row {
            Some(v) => values.extend_from_slice(v),
            None => values.extend(std::iter::repeat_n(0.0f32, len)),
        }
        valid.push(row.is_some());
    }
    let nulls = if valid.iter().all(|&v| v) {
        None
    } else {
        Some(NullBuffer::from(valid))
    };
    // Every row contributed exactly `len` values above, so the lengths agree.
    Arc::new(FixedSizeListArray::new(
        Arc::new(vector_item_field()),
        len as i32,
        Arc::new(Float32Array::from(values)),
        nulls,
    ))
}
