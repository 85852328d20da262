//! The stages between device files and datasets, in data-flow order: [`sync`] puts a session on
//! a fixed-rate grid, [`segment`] and [`split`] label episodes, [`ingest`] runs the chain over
//! many sessions, [`merge`] joins the folders of a sharded ingest, and [`verify`] re-checks what was written. Algorithms are pure functions; the
//! functions that rewrite files beside them say so in their names. [`clocks`] (TTL lines, the
//! gaze-hand lead) and [`receive_times`] (a recorder's arrival stamps) find the clock mappings
//! `session.toml` gives the sync.

#[doc(hidden)]
pub mod clocks;
pub mod fuzzing;
pub mod ingest;
pub mod merge;
pub mod receive_times;
pub mod report;
pub mod resegment;
pub mod segment;
pub mod session_clocks;
pub mod shard_record;
pub mod split;
pub mod sync;
pub mod verify;
