//! Each column's values for a run of one episode's rows: the numbers of every numeric feature
//! (also what the statistics count), the images as `struct<bytes, path>`, the language rows,
//! and the gaze normalized or, for AV-ALOHA, filled across invalid frames. Its own file because
//! it is the one place that turns a recorded frame into LeRobot's row.

use std::sync::Arc;

use arrow::array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Float64Array,
    Int64Array, StringArray, StringBuilder, StructArray,
};
use arrow::datatypes::{DataType, Field};

use super::features::{image_fields, language_row_fields, list_item, Feature, Kind, Source};
use gazeline_session::episode::Frame;
use gazeline_session::ImageEncoding;

/// Gaze in [-1, 1] of the eye's image: `2 x / W - 1`, `2 y / H - 1` (AV-ALOHA's formula).
pub(super) fn normalize(px: [f32; 2], width: u32, height: u32) -> [f32; 2] {
    [
        (2.0 * f64::from(px[0]) / f64::from(width) - 1.0) as f32,
        (2.0 * f64::from(px[1]) / f64::from(height) - 1.0) as f32,
    ]
}

/// One eye's normalized gaze on every frame, filled across invalid frames as AV-ALOHA's
/// recorder fills between eye samples: linearly between the valid frames around a gap, held
/// before the first and after the last, the image centre (0, 0) when none is valid.
pub(super) fn filled_eye(values: &[Option<[f32; 2]>]) -> Vec<[f32; 2]> {
    let valid: Vec<(usize, [f32; 2])> = values
        .iter()
        .enumerate()
        .filter_map(|(i, v)| v.map(|v| (i, v)))
        .collect();
    if valid.is_empty() {
        return vec![[0.0; 2]; values.len()];
    }
    let mut out = Vec::with_capacity(values.len());
    let mut k = 0usize;
    for i in 0..values.len() {
        while k + 1 < valid.len() && valid[k + 1].0 <= i {
            k += 1;
        }
        let (i0, v0) = valid[k];
        let v = if i <= i0 || k + 1 == valid.len() {
            v0
        } else {
            let (i1, v1) = valid[k + 1];
            let t = (i - i0) as f64 / (i1 - i0) as f64;
            [0, 1].map(|d| (f64::from(v0[d]) + t * (f64::from(v1[d]) - f64::from(v0[d]))) as f32)
        };
        out.push(v);
    }
    out
}

/// The per-episode context of a row.
pub(super) struct RowContext<'a> {
    pub(super) fps: u32,
    pub(super) episode_index: i64,
    pub(super) first_index: i64,
    pub(super) frames: &'a [Frame],
    pub(super) encoding: ImageEncoding,
    /// The episode's task (its instruction) in the task list.
    pub(super) task_index: i64,
    /// Task index of subtask `k` (`annotation.human.subtask`); unsegmented frames point at
    /// the episode's task.
    pub(super) subtask_tasks: &'a [i64],
    /// The frame size, for normalized gaze.
    pub(super) width_px: u32,
    pub(super) height_px: u32,
    /// AV-ALOHA's filled eyes, per frame (empty unless that layout).
    pub(super) eyes: [Vec<[f32; 2]>; 2],
    /// (start frame, subtask name) of each subtask, for the language rows.
    pub(super) subtask_starts: Vec<(u32, String)>,
}

impl RowContext<'_> {
    fn subtask_task(&self, f: &Frame) -> i64 {
        f.subtask_index
            .and_then(|s| self.subtask_tasks.get(usize::from(s)).copied())
            .unwrap_or(self.task_index)
    }
}

/// One numeric value vector of `source` at row `row`, and whether it enters the statistics.
pub(super) fn numeric(source: Source, f: &Frame, ctx: &RowContext, row: usize) -> (Vec<f64>, bool) {
    let v = |x: &[f32]| x.iter().map(|&v| f64::from(v)).collect::<Vec<_>>();
    let b = |x: bool| if x { 1.0 } else { 0.0 };
    match source {
        Source::State => (v(&f.state), true),
        Source::Action => (v(&f.action), !f.action_is_pad),
        Source::GazeLeft => (
            v(&f.gaze_left_px.unwrap_or([0.0; 2])),
            f.gaze_left_px.is_some(),
        ),
        Source::GazeRight => (
            v(&f.gaze_right_px.unwrap_or([0.0; 2])),
            f.gaze_right_px.is_some(),
        ),
        Source::GazeLeftNorm => match f.gaze_left_px {
            Some(px) => (v(&normalize(px, ctx.width_px, ctx.height_px)), true),
            None => (vec![0.0; 2], false),
        },
        Source::GazeRightNorm => match f.gaze_right_px {
            Some(px) => (v(&normalize(px, ctx.width_px, ctx.height_px)), true),
            None => (vec![0.0; 2], false),
        },
        Source::EyeLeft => (v(&ctx.eyes[0][row]), true),
        Source::EyeRight => (v(&ctx.eyes[1][row]), true),
        Source::GazeValid => (vec![b(f.gaze_left_px.is_some())], true),
        Source::GazeRightValid => (vec![b(f.gaze_right_px.is_some())], true),
        Source::ActionIsPad => (vec![b(f.action_is_pad)], true),
        Source::TSession => (vec![f.t_session_s], true),
        Source::CameraFrameIndex => (vec![f.camera_frame_index as f64], true),
        Source::TCameraDevice => (vec![f.t_camera_device_s], true),
        Source::TCameraSession => (vec![f.t_camera_session_s], true),
        Source::CameraFrameAge => (vec![f.camera_frame_age_s], true),
        Source::CameraStale => (vec![b(f.camera_stale)], true),
        Source::StateAge => (vec![f.state_age_s], true),
        Source::StateStale => (vec![b(f.state_stale)], true),
        Source::Subtask => (vec![ctx.subtask_task(f) as f64], true),
        Source::TaskIndex => (vec![ctx.task_index as f64], true),
        // The column holds float32: the statistics are of the stored value.
        Source::Timestamp => (vec![f64::from(f.timestamp_s(ctx.fps) as f32)], true),
        Source::FrameIndex => (vec![f64::from(f.frame_index)], true),
        Source::EpisodeIndex => (vec![ctx.episode_index as f64], true),
        Source::Index => (vec![(ctx.first_index + row as i64) as f64], true),
        Source::ImageLeft
        | Source::ImageRight
        | Source::LanguagePersistent
        | Source::LanguageEvents => (Vec::new(), false),
    }
}

/// The language column of `rows`: every frame of an episode carries the episode's subtask
/// rows (`role` assistant, `style` subtask, `content` the subtask's name, `timestamp` its first
/// frame's), LeRobot's "persistent" state; `language_events` is an empty list on every frame.
fn language_column(ctx: &RowContext, rows: usize, persistent: bool) -> ArrayRef {
    let fields = language_row_fields(persistent);
    let per_frame = if persistent {
        ctx.subtask_starts.len()
    } else {
        0
    };
    let n = rows * per_frame;
    let mut role = StringBuilder::new();
    let mut content = StringBuilder::new();
    let mut style = StringBuilder::new();
    let mut timestamp = Vec::with_capacity(n);
    let mut camera = StringBuilder::new();
    let starts: &[(u32, String)] = if persistent { &ctx.subtask_starts } else { &[] };
    for _ in 0..rows {
        for (start, name) in starts {
            role.append_value("assistant");
            content.append_value(name);
            style.append_value("subtask");
            // The first frame's own timestamp, float32 as the `timestamp` column stores it.
            timestamp.push((f64::from(*start) / f64::from(ctx.fps)) as f32);
            camera.append_null();
        }
    }
    let json_item = match fields[fields.len() - 1].data_type() {
        DataType::List(item) => item.clone(),
        _ => Arc::new(Field::new_list_field(DataType::Utf8, true)),
    };
    let tool_calls = arrow::array::ListArray::new_null(json_item, n);
    let mut children: Vec<ArrayRef> = vec![
        Arc::new(role.finish()),
        Arc::new(content.finish()),
        Arc::new(style.finish()),
    ];
    if persistent {
        children.push(Arc::new(Float32Array::from(timestamp)));
    }
    children.push(Arc::new(camera.finish()));
    children.push(Arc::new(tool_calls));
    let rows_array = StructArray::new(fields.clone(), children, None);
    let offsets = arrow::buffer::OffsetBuffer::from_lengths(std::iter::repeat_n(per_frame, rows));
    Arc::new(arrow::array::ListArray::new(
        Arc::new(Field::new_list_field(DataType::Struct(fields), true)),
        offsets,
        Arc::new(rows_array),
        None,
    ))
}

pub(super) fn column(
    feature: &Feature,
    ctx: &RowContext,
    rows: std::ops::Range<usize>,
) -> ArrayRef {
    let frames = &ctx.frames[rows.clone()];
    let ext = match ctx.encoding {
        ImageEncoding::Jpeg => "jpg",
        ImageEncoding::Png => "png",
    };
    let image = |get: fn(&Frame) -> &[u8]| -> ArrayRef {
        let bytes = BinaryArray::from_iter_values(frames.iter().map(get));
        let paths = StringArray::from_iter_values(
            frames
                .iter()
                .map(|f| format!("frame_{:06}.{ext}", f.frame_index)),
        );
        // Two columns of equal length and the declared types: cannot fail.
        Arc::new(StructArray::new(
            image_fields(),
            vec![Arc::new(bytes), Arc::new(paths)],
            None,
        ))
    };
    match (feature.source, feature.kind) {
        (Source::LanguagePersistent, _) => language_column(ctx, frames.len(), true),
        (Source::LanguageEvents, _) => language_column(ctx, frames.len(), false),
        (Source::ImageLeft, _) => image(|f| &f.image_left),
        (Source::ImageRight, _) => image(|f| &f.image_right),
        (source, Kind::Vector(n)) => {
            let values: Vec<f32> = rows
                .clone()
                .zip(frames)
                .flat_map(|(row, f)| numeric(source, f, ctx, row).0)
                .map(|v| v as f32)
                .collect();
            Arc::new(FixedSizeListArray::new(
                Arc::new(list_item()),
                n as i32,
                Arc::new(Float32Array::from(values)),
                None,
            ))
        }
        (Source::Timestamp, _) => Arc::new(Float32Array::from_iter_values(
            frames.iter().map(|f| f.timestamp_s(ctx.fps) as f32),
        )),
        (source, Kind::Bool) => Arc::new(BooleanArray::from_iter(
            rows.clone()
                .zip(frames)
                .map(|(row, f)| Some(numeric(source, f, ctx, row).0[0] != 0.0)),
        )),
        (Source::TSession, _) => Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_session_s),
        )),
        (Source::TCameraDevice, _) => Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_camera_device_s),
        )),
        (Source::TCameraSession, _) => Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.t_camera_session_s),
        )),
        (Source::CameraFrameAge, _) => Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.camera_frame_age_s),
        )),
        (Source::StateAge, _) => Arc::new(Float64Array::from_iter_values(
            frames.iter().map(|f| f.state_age_s),
        )),
        (Source::CameraFrameIndex, _) => Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| f.camera_frame_index as i64),
        )),
        (Source::Subtask, _) => Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| ctx.subtask_task(f)),
        )),
        (Source::TaskIndex, _) => Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|_| ctx.task_index),
        )),
        (Source::FrameIndex, _) => Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| i64::from(f.frame_index)),
        )),
        (Source::EpisodeIndex, _) => Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|_| ctx.episode_index),
        )),
        (Source::Index, _) => Arc::new(Int64Array::from_iter_values(
            rows.map(|r| ctx.first_index + r as i64),
        )),
        // Every other source is a vector or a bool, handled above.
        (_, _) => Arc::new(Float64Array::from(vec![0.0; frames.len()])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn av_aloha_eyes_are_filled_linearly_across_gaps_and_held_at_the_ends() {
        let some = |x: f32, y: f32| Some([x, y]);
        let filled = filled_eye(&[None, some(0.0, 1.0), None, None, some(0.6, -0.5), None]);
        let want = [
            [0.0, 1.0],
            [0.0, 1.0],
            [0.2, 0.5],
            [0.4, 0.0],
            [0.6, -0.5],
            [0.6, -0.5],
        ];
        for (got, want) in filled.iter().zip(want) {
            assert!((got[0] - want[0]).abs() < 1e-6 && (got[1] - want[1]).abs() < 1e-6);
        }
        assert_eq!(
            filled_eye(&[None, None]),
            vec![[0.0; 2]; 2],
            "no gaze: centre"
        );
        assert_eq!(normalize([0.0, 256.0], 256, 256), [-1.0, 1.0]);
        assert_eq!(normalize([128.0, 64.0], 256, 256), [0.0, -0.5]);
    }
}
