//! Training the radar-Lidar fusion detector on prepared RADIATE data: the training config (TOML,
//! presets `paper` and `tiny`), a deterministic background loader with augmentation, SGD with
//! momentum or AdamW (both `candle_nn::Optimizer`s) with warm-up and step or cosine schedules,
//! Stochastic Weight Averaging, atomic checkpoints and the [`Trainer`] loop, which reports its
//! progress through [`TrainEvent`]s.
//!
//! ```no_run
//! use trainer::{Start, TrainConfig, TrainEvent, TrainJob, Trainer};
//!
//! # fn main() -> Result<(), trainer::TrainError> {
//! let mut config = TrainConfig::tiny();
//! config.run.iterations = 100;
//! let job = TrainJob {
//!     data: vec!["data/prep".into()],
//!     start: Start::New { config: Box::new(config), force: false, init: None },
//!     out: "runs/tiny".into(),
//!     device: candle_core::Device::Cpu,
//! };
//! let summary = Trainer::new(job)?.run(&mut |event| {
//!     if let TrainEvent::Evaluated { done, ap50, .. } = event {
//!         eprintln!("iteration {done}: AP50 {ap50:.3}");
//!     }
//! })?;
//! println!("{} iterations at {:.2} it/s", summary.iterations, summary.iterations_per_second);
//! # Ok(()) }
//! ```

/// Joint augmentation of radar, BEV and boxes.
pub mod augment;
/// Stochastic Weight Averaging.
pub mod average;
/// Writing checkpoints.
pub mod checkpoint;
/// The training config and its presets.
pub mod config;
/// The optimiser's in-place CPU update.
mod cpu_step;
/// The crate's error type.
pub mod error;
/// The deterministic background batch loader.
pub mod loader;
/// SGD / AdamW, LR schedules, clipping.
pub mod optim;
/// Data-parallel training: gradient synchronisation (in-process threads, NCCL).
pub mod parallel;
/// The training loop.
pub mod trainer;

pub use augment::AugmentConfig;
pub use config::{DataConfig, RunConfig, TrainConfig};
pub use error::{Result, TrainError};
pub use optim::{Gradients, LrSchedule, Optimizer, OptimizerConfig, OptimizerKind, SolverConfig};
pub use trainer::{Start, StepLog, TrainEvent, TrainJob, TrainSummary, Trainer};
