//! Reading a shard's rows back for both merges: an episode's row group, cut again into the
//! writers' batches with columns swapped in, and the values the statistics see (numeric rows,
//! selection flags, the pixel histograms of the records).

use std::path::Path;

use arrow::array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array,
};
use arrow::datatypes::SchemaRef;
use arrow::record_batch::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::{ShardIn, EXPORT_SHARD_FILE};
use crate::stats::{ExactStats, PixelStats};
use gazeline_base::error::{Error, IoContext, Result};

/// Rows per batch, as the writers write them (a page boundary depends on it).
const BATCH_ROWS: usize = 256;

/// One episode's rows as written by a shard: its row group, read back whole.
pub(super) fn read_row_group(path: &Path, row_group: usize) -> Result<RecordBatch> {
    let file = std::fs::File::open(path).at(path)?;
    let err = |e: parquet::errors::ParquetError| {
        Error::invalid(path, format!("reading Parquet row group {row_group}: {e}"))
    };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(err)?;
    let rows = builder
        .metadata()
        .row_groups()
        .get(row_group)
        .map(|rg| rg.num_rows() as usize)
        .ok_or_else(|| Error::invalid(path, format!("has no row group {row_group}")))?;
    let schema = builder.schema().clone();
    let reader = builder
        .with_row_groups(vec![row_group])
        .with_batch_size(rows.max(1))
        .build()
        .map_err(err)?;
    let batches = reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;
    arrow::compute::concat_batches(&schema, &batches)
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))
}

/// The Arrow schema (with its metadata) of a Parquet file.
pub(super) fn file_schema(path: &Path) -> Result<SchemaRef> {
    let file = std::fs::File::open(path).at(path)?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| Error::invalid(path, format!("reading Parquet: {e}")))?;
    Ok(builder.schema().clone())
}

/// `batch` with the columns named in `replace` swapped, under `schema`, cut into the writers'
/// batches.
pub(super) fn rebatch(
    path: &Path,
    schema: &SchemaRef,
    batch: &RecordBatch,
    replace: &[(&str, ArrayRef)],
) -> Result<Vec<RecordBatch>> {
    let mut columns: Vec<ArrayRef> = batch.columns().to_vec();
    for (name, array) in replace {
        let i = schema
            .index_of(name)
            .map_err(|_| Error::invalid(path, format!("no column `{name}`")))?;
        columns[i] = array.clone();
    }
    let whole = RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| Error::invalid(path, format!("rows do not fit the export schema: {e}")))?;
    let n = whole.num_rows();
    Ok((0..n)
        .step_by(BATCH_ROWS)
        .map(|start| whole.slice(start, BATCH_ROWS.min(n - start)))
        .collect())
}

pub(super) fn column<'a>(path: &Path, batch: &'a RecordBatch, name: &str) -> Result<&'a ArrayRef> {
    batch
        .column_by_name(name)
        .ok_or_else(|| Error::invalid(path, format!("no column `{name}`")))
}

/// A column's rows as f64 vectors (the values the writers' statistics see), for the numeric
/// types the exports write.
pub(super) fn numeric_rows(path: &Path, name: &str, array: &ArrayRef) -> Result<Vec<Vec<f64>>> {
    let bad = || Error::invalid(path, format!("column `{name}`: not a numeric column"));
    let any = array.as_any();
    let rows = if let Some(list) = any.downcast_ref::<FixedSizeListArray>() {
        let n = list.value_length() as usize;
        let values = list
            .values()
            .as_any()
            .downcast_ref::<Float32Array>()
            .ok_or_else(bad)?;
        (0..list.len())
            .map(|r| {
                let start = list.value_offset(r) as usize;
                (0..n).map(|d| f64::from(values.value(start + d))).collect()
            })
            .collect()
    } else if let Some(a) = any.downcast_ref::<Float32Array>() {
        a.values().iter().map(|v| vec![f64::from(*v)]).collect()
    } else if let Some(a) = any.downcast_ref::<Float64Array>() {
        a.values().iter().map(|v| vec![*v]).collect()
    } else if let Some(a) = any.downcast_ref::<Int64Array>() {
        a.values().iter().map(|v| vec![*v as f64]).collect()
    } else if let Some(a) = any.downcast_ref::<BooleanArray>() {
        (0..a.len())
            .map(|i| vec![if a.value(i) { 1.0 } else { 0.0 }])
            .collect()
    } else {
        return Err(bad());
    };
    Ok(rows)
}

pub(super) fn bools(path: &Path, name: &str, array: &ArrayRef) -> Result<Vec<bool>> {
    let a = array
        .as_any()
        .downcast_ref::<BooleanArray>()
        .ok_or_else(|| Error::invalid(path, format!("column `{name}`: not a bool column")))?;
    Ok((0..a.len()).map(|i| a.value(i)).collect())
}

pub(super) fn push_rows(
    stats: &mut ExactStats,
    path: &Path,
    name: &str,
    rows: &[Vec<f64>],
) -> Result<()> {
    for (r, v) in rows.iter().enumerate() {
        stats.push(v).map_err(|d| {
            Error::invalid(
                path,
                format!("column `{name}`, row {r}, dimension {d}: expected a finite number"),
            )
        })?;
    }
    Ok(())
}

pub(super) fn sum_pixels(
    inputs: &[ShardIn],
    feature: &str,
    path: &Path,
) -> Result<Option<PixelStats>> {
    let mut total: Option<PixelStats> = None;
    for s in inputs {
        let Some(p) = s.record.pixels.iter().find(|p| p.feature == feature) else {
            continue;
        };
        let mut hist = [[0u64; 256]; 3];
        if p.histograms.len() != 3 || p.histograms.iter().any(|h| h.len() != 256) {
            return Err(Error::invalid(
                s.dir.join(EXPORT_SHARD_FILE),
                format!("pixels of `{feature}`: expected 3 histograms of 256 counts"),
            ));
        }
        for (c, h) in p.histograms.iter().enumerate() {
            hist[c].copy_from_slice(h);
        }
        let stats = PixelStats::from_histograms(hist, p.frames);
        match &mut total {
            None => total = Some(stats),
            Some(t) => t.absorb(&stats),
        }
    }
    let _ = path;
    Ok(total)
}
