//! The task list: each episode's instruction (or the dataset's task name), then for releases
//! without language columns the subtask names, and where every episode and subtask points in
//! it. Its own file because the data rows (`task_index`) and the metadata (`tasks.jsonl`,
//! `tasks.parquet`) both read it, and it is built from the whole export, not the shard.

use std::path::Path;

use super::features::Layout;
use gazeline_base::error::Result;
use gazeline_formats::dataset::DatasetManifest;

/// The task list and where each episode and subtask points in it.
pub(super) struct TaskTable {
    pub(super) tasks: Vec<String>,
    /// Per episode id: the episode's task.
    pub(super) episode_task: std::collections::HashMap<String, i64>,
    /// Per subtask (dataset order): its task, for `annotation.human.subtask` (empty with
    /// language columns).
    pub(super) subtask_tasks: Vec<i64>,
}

/// Tasks: the episodes' instructions in export order of first use (the dataset's task name
/// for an episode without one), then, for releases without language columns, the subtask
/// names. Reads only each episode file's header.
pub(super) fn task_table(
    dataset_dir: &Path,
    manifest: &DatasetManifest,
    layout: Layout,
) -> Result<TaskTable> {
    let mut tasks: Vec<String> = Vec::new();
    let index_of = |t: &str, tasks: &mut Vec<String>| -> i64 {
        match tasks.iter().position(|x| x == t) {
            Some(i) => i as i64,
            None => {
                tasks.push(t.to_string());
                (tasks.len() - 1) as i64
            }
        }
    };
    // The task list of the whole export, whichever share `plan` is: every shard of a sharded
    // export then carries the same tasks (what `gazeline merge` requires).
    let (whole, _) = crate::plan(manifest);
    let mut by_id = std::collections::HashMap::new();
    for p in &whole {
        let meta =
            gazeline_formats::frame_table::read_episode_meta(&dataset_dir.join(&p.entry.parquet))?;
        let instruction = meta
            .instruction
            .as_deref()
            .map(str::trim)
            .filter(|t| !t.is_empty())
            .unwrap_or(&manifest.task)
            .to_string();
        by_id.insert(p.entry.id.clone(), index_of(&instruction, &mut tasks));
    }
    let episode_task = by_id;
    let subtask_tasks = if layout.language_columns() {
        Vec::new()
    } else {
        manifest
            .subtask_names
            .iter()
            .map(|n| index_of(n, &mut tasks))
            .collect()
    };
    Ok(TaskTable {
        tasks,
        episode_task,
        subtask_tasks,
    })
}
