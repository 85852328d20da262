//! Integration tests of training, resuming and evaluation.

mod adamw_parity;
mod init;
mod state_noise;
mod table_i;
mod train;
mod train_errors;
