//! The trainer crate's error type.

use std::path::PathBuf;

/// What can stop a training run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A training config value or file is unusable (names the key or the file).
    #[error("{0}")]
    Config(String),
    /// The data cannot be trained on as configured (grid or class mismatch, no frames).
    #[error("{}: {reason}", path.display())]
    Data {
        /// The dataset folder.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The run folder cannot be started or resumed as asked.
    #[error("{}: {reason}", path.display())]
    Run {
        /// The run folder.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The model could not be built, loaded or evaluated.
    #[error(transparent)]
    Detector(#[from] detector::DetectorError),
    /// A prepared dataset could not be read.
    #[error(transparent)]
    Prepared(#[from] radiate_io::prepared::PreparedError),
    /// A Candle operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A checkpoint file (optimiser state, weight average) could not be read back.
    #[error("{}: {reason}", path.display())]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// An output could not be written.
    #[error("{}: {source}", path.display())]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Too many steps in a row had a non-finite loss or gradient.
    #[error("{count} non-finite steps in a row (last at iteration {iteration}: {reason}); stopping")]
    NonFinite {
        /// Consecutive bad steps.
        count: usize,
        /// The last one.
        iteration: usize,
        /// Its reason.
        reason: String,
    },
    /// The data loader's threads stopped.
    #[error("the data loader stopped: {0}")]
    Loader(String),
    /// A data-parallel collective failed (another rank stopped, NCCL reported an error).
    #[error("rank {rank}: {reason}")]
    Parallel {
        /// This process's (or thread's) rank.
        rank: usize,
        /// What failed.
        reason: String,
    },
}

impl TrainError {
    /// Whether the user's input (a config, the data, a run folder, a checkpoint) is at fault,
    /// rather than the machine or the run itself.
    pub fn is_bad_input(&self) -> bool {
        match self {
            TrainError::Config(_)
            | TrainError::Data { .. }
            | TrainError::Run { .. }
            | TrainError::Checkpoint { .. } => true,
            TrainError::Detector(e) => e.is_bad_input(),
            TrainError::Prepared(e) => e.is_bad_input(),
            TrainError::Candle(_)
            | TrainError::Write { .. }
            | TrainError::NonFinite { .. }
            | TrainError::Loader(_)
            | TrainError::Parallel { .. } => false,
        }
    }
}

/// `Result` with [`TrainError`].
pub type Result<T, E = TrainError> = std::result::Result<T, E>;

/// Maps an I/O error on `path` to [`TrainError::Write`].
pub(crate) fn write_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Write { path: path.to_path_buf(), source }
}
