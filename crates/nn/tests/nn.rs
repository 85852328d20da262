//! Integration tests of the networks: parity with PyTorch on stored fixtures.

mod model_parity;
