//! Writers of the dataset formats: one module per file format.

pub mod mcap;
pub mod parquet;
