//! The paper's networks in candle. Each network is one file with a `Config` (`config.json`)
//! and modules built from a `VarBuilder` by the PyTorch name of their tensors, so a `torch.nn`
//! state_dict saved as safetensors loads as it is (`docs/model.md`).
//!
//! - `device`: `--device cpu|cuda[:N]`, and which ops run where.
//! - `conv`: the 3x3 convolution (forward and backward) the encoders train and run on; candle's
//!   own CPU `conv2d` is 4x (forward) to 11x (backward) slower than PyTorch's.
//! - `softmax`: a differentiable fast softmax over the last dimension (candle-nn's fast kernel
//!   has no backward, and gradients would silently stop there).
//! - `encoder`: the global encoder (five convs + spatial softmax keypoints) and the foveated
//!   encoder (convs + global average pooling).
//! - `layers`, `temporal`, `mdn`: Linear/LayerNorm/MLP, the temporal block (Transformer, LSTM,
//!   non-sequential) with incremental steps, the mixture density head.
//! - `gaze`, `policy`: the two networks. `config`: `config.json`. `io`: model folders.

pub mod config;
pub mod conv;
pub mod device;
pub mod encoder;
pub mod gaze;
pub mod io;
pub mod layers;
pub mod mdn;
pub mod policy;
pub mod softmax;
pub mod temporal;

pub use config::{Arch, ModelConfig, Net};
pub use device::DeviceSpec;
pub use gaze::GazePredictor;
pub use policy::PolicyPredictor;
