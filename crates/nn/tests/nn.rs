//! Integration tests of the networks: parity with PyTorch on stored fixtures, the MDN read-outs
//! against hand-computed values, and the errors of a damaged model folder.

mod mdn_readout;
mod model_parity;
mod weight_errors;
