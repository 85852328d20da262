//! Integration tests of training, resuming, evaluation and the analysis figures.

mod adamw_parity;
mod figures;
mod init;
mod state_noise;
mod table_i;
mod train;
mod train_errors;
