//! Training, evaluation and analysis of the paper's networks on gazeline datasets: [`train`]
//! (AdamW, seeded, resumable), [`eval`] (Table I), [`analysis`] (attention maps, figures, the
//! Rerun recording behind the `rerun` feature).

pub mod analysis;
pub mod eval;
pub mod train;
