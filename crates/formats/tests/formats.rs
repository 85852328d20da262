//! Integration tests of the formats crate: MCAP episodes written, read back and checked.

mod mcap_episode;
