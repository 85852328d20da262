//! gazeline's own on-disk formats, each in one module that writes it, reads it back through the
//! same types, and checks it: CDR and the ROS 2 messages, MCAP episodes, Parquet frame tables and
//! the dataset folder. The conversions to other ecosystems' formats (training shards, LeRobot)
//! are the `gazeline-export` crate's.

pub mod cdr;
pub mod dataset;
pub mod frame_table;
pub mod mcap;
pub mod ros2;
