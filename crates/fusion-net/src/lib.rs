//! The radar-Lidar fusion backbone of Munir et al. (Table I, Eq. 1-4) with fast depthwise convolutions.
//!
//! Build a [`FusionNet`] from a [`FusionNetConfig`] (a preset by name, or TOML) and a
//! `VarBuilder`; `forward_t(radar, bev, train)` maps (B, 3, H, W) inputs to (B, C, H/16, W/16)
//! features for the detection head. docs/FUSION_NET.md explains every choice.

/// BatchNorm as fused CPU custom ops (training and inference), candle-nn's layer elsewhere.
pub mod batch_norm;
/// Configuration: every number of Table I as a field, fusion modes, presets, TOML.
pub mod config;
/// Depthwise convolution as a Candle custom op (fast CPU kernel and, with the `cuda` feature,
/// CUDA kernels, forward and backward); candle's grouped conv2d is the tests' reference.
pub mod depthwise;
/// The CUDA launches of the depthwise op (tiling always, kernels with the `cuda` feature).
mod depthwise_cuda;
/// Primitive layers: 1x1 convolution as matmul, patch convolution, depthwise layer, BatchNorm.
pub mod layers;
/// The blocks of Table I, the attention gate, branches and the two-branch network.
pub mod net;
/// Activation recomputation (gradient checkpointing) of a unit as a custom op.
pub mod recompute;
/// Analytic parameter and FLOP counts per block.
pub mod summary;

pub use config::{ConfigError, Fusion, FusionNetConfig, PfsMerge};
pub use net::{FusionNet, trainable_vars};
pub use summary::{BlockSummary, backbone_params, block_summaries};
