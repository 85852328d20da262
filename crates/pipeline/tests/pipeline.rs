//! Integration tests of the pipeline crate: ingest, export, the bad-input corpus, schemas,
//! fuzz regressions. One test binary (see `docs/ARCHITECTURE.md`).

#[path = "../../../tests/common/mod.rs"]
mod common;

mod bad_inputs;
mod export;
mod fuzz_regressions;
mod ingest;
mod schemas;
mod synth_to_dataset;
