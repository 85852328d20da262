//! Every on-disk format gazeline writes, each in one module that writes it, reads it back through
//! the same types, and checks it: CDR and the ROS 2 messages, MCAP episodes, Parquet frame
//! tables, the dataset folder, training shards and LeRobot datasets.

pub mod cdr;
pub mod dataset;
pub mod export;
pub mod frame_table;
pub mod mcap;
pub mod ros2;
