//! The oriented two-stage detection head: rotated RPN, ROIAlignRotated and the box head.
//!
//! Boxes are [`Obb`] (detectron2 XYWHA: pixels, degrees counter-clockwise as displayed, image y
//! down) everywhere; other conventions live only in `coco_eval::boxes`. Rotated IoU comes from
//! `coco_eval::obb`, the workspace's one implementation.

/// Rotated anchors on a feature map (detectron2 `RotatedAnchorGenerator`).
pub mod anchors;
/// Oriented box coding (detectron2 `Box2BoxTransformRotated`).
pub mod coder;
/// The RPN's 3x3 convolution as a CPU custom op that rebuilds its im2col columns in backward.
pub mod conv3x3;
/// The crate's error type.
pub mod error;
/// The whole head: `OrientedHead`, `HeadConfig`, targets, losses, detections.
pub mod head;
/// The box head's fully connected layer with a lighter backward (one weight-sized gradient).
pub mod linear;
/// Stable BCE-with-logits and smooth L1 on tensors.
pub mod loss;
/// Ground-truth matching on rotated IoU and balanced sampling.
pub mod matcher;
/// Rotated NMS, greedy and per class, with a bound check before the exact IoU.
pub mod nms;
/// ROIAlignRotated (detectron2, aligned) as a Candle custom op: CPU forward and backward, and
/// CUDA forward and backward with the `cuda` feature.
pub mod roi_align;
/// The CUDA launches of ROIAlignRotated.
#[cfg(feature = "cuda")]
mod roi_align_cuda;
/// The RoI stage: sampling, pooling, the 2-FC box head, losses, inference.
pub mod roi_heads;
/// The rotated RPN: head, anchor labels, loss, proposals.
pub mod rpn;
/// Per-image ground-truth targets and detections, shared by both stages.
pub mod targets;

pub use coco_eval::obb::Obb;
pub use error::{Result, RpnError};
pub use head::{HeadConfig, HeadLosses, LossStats, OrientedHead};
pub use roi_heads::RoiConfig;
pub use rpn::{Proposal, RpnConfig};
pub use targets::{Detection, ImageTargets};
