//! Model building blocks in candle. Networks follow `docs/model.md`/`reference/model.md`: each
//! module is built from a `VarBuilder` by the PyTorch name of its tensors, so a `torch.nn`
//! state_dict saved as safetensors loads as it is.
//!
//! - `conv`: the 3x3 convolution (forward and backward) the encoders train and run on; candle's
//!   own CPU `conv2d` is 4x (forward) to 11x (backward) slower than PyTorch's.
//! - `softmax`: a differentiable fast softmax over the last dimension (candle-nn's fast kernel
//!   has no backward, and gradients would silently stop there).
//! - `encoder`: the global encoder (five convs + spatial softmax keypoints) and the foveated
//!   encoder (convs + global average pooling).

pub mod conv;
pub mod encoder;
pub mod softmax;
