//! The radar-Lidar fusion detector as one model: the fusion-net backbone (Munir et al., Table I)
//! under the rpn-obb oriented two-stage head, built from a [`ModelConfig`] with seeded
//! initialisation; checkpoints read back; inference and pycocotools-identical rotated COCO
//! evaluation on prepared frames, and detection on raw RADIATE sequences.
//!
//! ```
//! use candle_core::Device;
//! use detector::{Detector, ModelConfig};
//!
//! # fn main() -> Result<(), detector::DetectorError> {
//! let mut cfg = ModelConfig { backbone: fusion_net::FusionNetConfig::tiny(), head: rpn_obb::HeadConfig::default() };
//! cfg.backbone.input.height = 64;
//! cfg.backbone.input.width = 64;
//! let det = Detector::new(&cfg, 0, &Device::Cpu)?;
//! // One 64x64 frame: a radar plane and the three BEV planes, u8.
//! let (radar, bev) = det.inputs(&[0; 64 * 64], &[0; 3 * 64 * 64], 1, 64, 64)?;
//! let detections = det.detect(&radar, bev.as_ref())?;
//! assert_eq!(detections.len(), 1);
//! # Ok(()) }
//! ```

/// Diagnostics: attention-gate values, anchor coverage and recall by object size.
pub mod analysis;
/// The checkpoint format and reading checkpoints back.
pub mod checkpoint;
/// `cpu` / `cuda:N` device names.
pub mod device;
/// The crate's error type.
pub mod error;
/// Inference and rotated COCO evaluation on prepared frames.
pub mod evaluate;
/// Seeded initialisation and the seed mixer.
pub mod init;
/// The machine's fp32 matmul rate, the yardstick of FLOP-limit ratios.
pub mod machine;
/// The model: [`ModelConfig`] and [`Detector`].
pub mod model;
/// Detection on raw RADIATE sequences.
pub mod sequence;
/// Parameter and FLOP counts of a model config.
pub mod summary;

pub use checkpoint::{Checkpoint, DataProvenance, TrainState};
pub use device::parse_device;
pub use error::{DetectorError, Result};
pub use evaluate::{Evaluation, Inference, evaluate, infer};
pub use init::derive_seed;
pub use model::{Detector, ModelConfig};
pub use sequence::{FrameDetections, SequenceDetections, SequenceEvent, SourceDetection, detect_sequence};
pub use summary::ModelSummary;
