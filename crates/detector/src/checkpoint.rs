//! The checkpoint format: a run folder's layout, the training state saved beside the weights,
//! and reading a checkpoint back (the `trainer` crate writes them).
//!
//! Layout of a run folder:
//! ```text
//! RUN/config.toml                 the resolved training config
//! RUN/checkpoints/iter_NNNNNNN/   model.safetensors, optimizer.safetensors, state.json
//!                                 [, average.safetensors: run.average_from's weight average]
//! RUN/last.json                   {"checkpoint": "checkpoints/iter_NNNNNNN"}
//! RUN/best.json                   {"checkpoint": "checkpoints/iter_NNNNNNN"}: the best AP50's
//!                                 (runs of earlier versions have a copy in RUN/best/ instead)
//! ```
//! Every folder is written under a `.tmp-` name and renamed into place when complete, and
//! `last.json` is replaced by rename, so a killed run leaves the previous checkpoint intact.

use std::fs;
use std::path::{Path, PathBuf};

use candle_core::Device;
use serde::{Deserialize, Serialize};

use crate::error::{DetectorError, Result};
use crate::model::{Detector, ModelConfig};

/// The model weights in a checkpoint folder (every variable, BatchNorm statistics included).
pub const MODEL_FILE: &str = "model.safetensors";
/// The optimiser state in a checkpoint folder.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// The [`TrainState`] in a checkpoint folder.
pub const STATE_FILE: &str = "state.json";
/// The pointer to a run's last checkpoint.
pub const LAST_FILE: &str = "last.json";
/// The pointer to a run's best checkpoint (by periodic evaluation's AP50).
pub const BEST_FILE: &str = "best.json";
/// The copy of a run's best checkpoint that runs of earlier radfuse versions wrote.
pub const BEST_DIR: &str = "best";
/// The weight average's file in a checkpoint folder; eval and detect load it instead of
/// `model.safetensors` when it is there.
pub const AVERAGE_FILE: &str = "average.safetensors";

/// The weights file of a checkpoint folder that inference and warm starts use: the weight
/// average when the run kept one, otherwise the last weights.
pub fn weights_file(dir: &Path) -> PathBuf {
    let average = dir.join(AVERAGE_FILE);
    if average.is_file() { average } else { dir.join(MODEL_FILE) }
}

/// Everything besides tensors needed to continue a run exactly.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrainState {
    /// Iterations completed (the next iteration to run).
    pub iteration: usize,
    /// The run's seed; every iteration's randomness is derived from (seed, iteration).
    pub seed: u64,
    /// Steps skipped because the loss or a gradient was not finite.
    pub skipped_steps: usize,
    /// Best AP50 seen by periodic evaluation, if any.
    pub best_ap50: Option<f64>,
    /// Iteration of the best checkpoint.
    pub best_iteration: Option<usize>,
    /// The resolved config, as TOML.
    pub config_toml: String,
    /// What the model was trained on: inference must prepare raw frames the same way.
    pub data: DataProvenance,
    /// Snapshots in `average.safetensors` (`run.average_from`), if it exists.
    #[serde(default)]
    pub average_count: Option<u64>,
    /// The weights file this run started from (`radfuse train --init`), if it did not start
    /// from the seeded initialisation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<PathBuf>,
}

/// The prepared dataset's grid, classes and preparation config, kept with every checkpoint so
/// that `radfuse detect` can turn raw RADIATE frames into the same inputs.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct DataProvenance {
    /// The prepared image grid.
    pub grid: radiate_io::prepared::Grid,
    /// Class names by id.
    pub classes: Vec<String>,
    /// The preparation config recorded in the dataset's sequence index.
    pub prepare_config: serde_json::Value,
}

/// The checkpoint folder `last.json` points to.
pub fn last(run: &Path) -> Result<PathBuf> {
    pointer(&run.join(LAST_FILE))
}

/// The checkpoint folder a pointer file (`last.json`, `best.json`) names, relative to its run.
fn pointer(file: &Path) -> Result<PathBuf> {
    let bad = |reason: String| DetectorError::Checkpoint { path: file.to_path_buf(), reason };
    let text = fs::read_to_string(file).map_err(|e| bad(e.to_string()))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let Some(rel) = value.get("checkpoint").and_then(|v| v.as_str()) else {
        return Err(bad("missing string field \"checkpoint\"".into()));
    };
    let rel = Path::new(rel);
    if rel.is_absolute() || rel.components().any(|c| matches!(c, std::path::Component::ParentDir)) {
        return Err(bad(format!("checkpoint {:?} must be a path inside the run folder", rel.display())));
    }
    Ok(file.parent().unwrap_or(Path::new(".")).join(rel))
}

/// Resolves a `--checkpoint RUN_OR_FILE` argument: a run folder (its best checkpoint if any,
/// else its last), a checkpoint folder, or a `model.safetensors` file. Returns the checkpoint
/// folder.
pub fn resolve(path: &Path) -> Result<PathBuf> {
    if path.is_file() {
        return Ok(path.parent().map(Path::to_path_buf).unwrap_or_default());
    }
    if path.join(MODEL_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    if path.join(BEST_FILE).is_file() {
        return pointer(&path.join(BEST_FILE));
    }
    if path.join(BEST_DIR).join(MODEL_FILE).is_file() {
        return Ok(path.join(BEST_DIR));
    }
    if path.join(LAST_FILE).is_file() {
        return last(path);
    }
    Err(DetectorError::NotACheckpoint { path: path.to_path_buf() })
}

/// Reads a checkpoint's state.json.
pub fn read_state(dir: &Path) -> Result<TrainState> {
    let path = dir.join(STATE_FILE);
    let bad = |reason: String| DetectorError::Checkpoint { path: path.clone(), reason };
    let text = fs::read(&path).map_err(|e| bad(e.to_string()))?;
    serde_json::from_slice(&text).map_err(|e| bad(format!("not a radfuse training state: {e}")))
}

/// A checkpoint opened for inference: its folder and state.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// The checkpoint folder.
    pub dir: PathBuf,
    /// Its state.json.
    pub state: TrainState,
}

impl Checkpoint {
    /// Opens a `--checkpoint RUN_OR_FILE` argument (see [`resolve`]).
    pub fn open(path: &Path) -> Result<Self> {
        let dir = resolve(path)?;
        let state = read_state(&dir)?;
        Ok(Self { dir, state })
    }

    /// The model it holds, from the saved training config.
    pub fn model_config(&self) -> Result<ModelConfig> {
        ModelConfig::from_toml_str(&self.state.config_toml).map_err(|e| DetectorError::Checkpoint {
            path: self.dir.join(STATE_FILE),
            reason: format!("saved config: {e}"),
        })
    }

    /// The preparation config of the data it was trained on (so that raw frames are prepared
    /// the same way).
    pub fn prepare_config(&self) -> Result<prepare::PrepareConfig> {
        serde_json::from_value(self.state.data.prepare_config.clone()).map_err(|e| DetectorError::Checkpoint {
            path: self.dir.join(STATE_FILE),
            reason: format!("the preparation config saved with the checkpoint: {e}"),
        })
    }

    /// The detector with these weights (the weight average when there is one).
    pub fn load_detector(&self, device: &Device) -> Result<Detector> {
        Detector::load(&self.model_config()?, &self.dir, device)
    }

    /// Checks that a prepared dataset has the grid and classes the model was trained on.
    pub fn check_data(&self, dataset: &radiate_io::prepared::PreparedDataset) -> Result<()> {
        if dataset.grid() != &self.state.data.grid || dataset.classes() != self.state.data.classes.as_slice() {
            return Err(DetectorError::DataMismatch {
                path: dataset.dir().to_path_buf(),
                reason: format!(
                    "its grid or classes ({:?}) differ from the data the model was trained on ({:?}); prepare it with \
                     the same config",
                    dataset.classes(),
                    self.state.data.classes
                ),
            });
        }
        Ok(())
    }
}
