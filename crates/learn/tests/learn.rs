//! Integration tests of training, resuming and evaluation.

mod train;
