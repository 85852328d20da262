//! Integration tests of the pipeline crate: ingest, export, merge, the bad-input corpus, schemas,
//! fuzz regressions, the named errors of a session folder, hand-computed state and action
//! oracles. One test binary (see `docs/ARCHITECTURE.md`).

#[path = "../../../tests/common/mod.rs"]
mod common;

mod bad_inputs;
mod export;
mod fuzz_regressions;
mod gaze_sources;
mod ingest;
mod merge;
mod named_errors;
mod schemas;
mod state_oracles;
mod sync_contract;
mod synth_to_dataset;
