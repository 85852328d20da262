//! The commands' own library: `inspect` (describe any input or output) and `demo` (the whole
//! flow on `sample_logs/`). They sit on top of every other crate, so they live beside the binary.
//! The work itself is done by the `gazeline-*` crates (see `docs/ARCHITECTURE.md`).

pub mod demo;
pub mod inspect;
