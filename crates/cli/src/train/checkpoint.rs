//! Training checkpoints: model weights (safetensors, BatchNorm statistics included), optimiser
//! momentum, iteration, RNG state and the resolved config, written atomically.
//!
//! Layout of a run folder:
//! ```text
//! RUN/config.toml                 the resolved training config
//! RUN/checkpoints/iter_NNNNNNN/   model.safetensors, optimizer.safetensors, state.json
//!                                 [, average.safetensors: run.average_from's weight average]
//! RUN/last.json                   {"checkpoint": "checkpoints/iter_NNNNNNN"}
//! RUN/best/                       a copy of the checkpoint with the best AP50
//! ```
//! Every folder is written under a `.tmp-` name and renamed into place when complete, and
//! `last.json` is replaced by rename, so a killed run leaves the previous checkpoint intact.

use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use super::average::WeightAverage;
use super::optim::Optimizer;

/// The weight average's file in a checkpoint folder; eval and detect load it instead of
/// `model.safetensors` when it is there.
pub const AVERAGE_FILE: &str = "average.safetensors";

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

/// Writes a checkpoint for `state.iteration` (with the weight average, if one has begun) and
/// points `last.json` at it.
pub fn save(
    run: &Path,
    vars: &VarMap,
    opt: &Optimizer,
    average: Option<&WeightAverage>,
    state: &TrainState,
) -> Result<PathBuf> {
    let dir_name = format!("iter_{:07}", state.iteration);
    let checkpoints = run.join("checkpoints");
    fs::create_dir_all(&checkpoints).with_context(|| format!("creating {}", checkpoints.display()))?;
    let tmp = checkpoints.join(format!(".tmp-{dir_name}"));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).with_context(|| format!("removing stale {}", tmp.display()))?;
    }
    fs::create_dir_all(&tmp)?;
    vars.save(tmp.join("model.safetensors")).context("saving model weights")?;
    opt.save(&tmp.join("optimizer.safetensors")).context("saving optimiser state")?;
    let mut state = state.clone();
    state.average_count = None;
    if let Some(avg) = average.filter(|a| a.count > 0) {
        avg.save(&tmp.join(AVERAGE_FILE)).context("saving the weight average")?;
        state.average_count = Some(avg.count);
    }
    fs::write(tmp.join("state.json"), serde_json::to_vec_pretty(&state)?)?;
    let final_dir = checkpoints.join(&dir_name);
    if final_dir.exists() {
        fs::remove_dir_all(&final_dir)?;
    }
    fs::rename(&tmp, &final_dir).with_context(|| format!("renaming into {}", final_dir.display()))?;
    let pointer = serde_json::json!({ "checkpoint": format!("checkpoints/{dir_name}") });
    write_atomic(&run.join("last.json"), &serde_json::to_vec_pretty(&pointer)?)?;
    Ok(final_dir)
}

/// Copies checkpoint `dir` to `RUN/best` atomically.
pub fn mark_best(run: &Path, dir: &Path) -> Result<()> {
    let tmp = run.join(".tmp-best");
    if tmp.exists() {
        fs::remove_dir_all(&tmp)?;
    }
    fs::create_dir_all(&tmp)?;
    for name in ["model.safetensors", "optimizer.safetensors", "state.json", AVERAGE_FILE] {
        if name == AVERAGE_FILE && !dir.join(name).exists() {
            continue;
        }
        fs::copy(dir.join(name), tmp.join(name)).with_context(|| format!("copying {name} to best"))?;
    }
    let best = run.join("best");
    if best.exists() {
        fs::remove_dir_all(&best)?;
    }
    fs::rename(&tmp, &best)?;
    Ok(())
}

/// The checkpoint folder `last.json` points to.
pub fn last(run: &Path) -> Result<PathBuf> {
    let pointer = run.join("last.json");
    let text = fs::read_to_string(&pointer).with_context(|| format!("reading {}", pointer.display()))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", pointer.display()))?;
    let Some(rel) = value.get("checkpoint").and_then(|v| v.as_str()) else {
        bail!("{}: missing string field \"checkpoint\"", pointer.display());
    };
    Ok(run.join(rel))
}

/// Resolves a `--checkpoint RUN_OR_FILE` argument: a run folder (its best checkpoint if any,
/// else its last), a checkpoint folder, or a `model.safetensors` file. Returns the checkpoint
/// folder.
pub fn resolve(path: &Path) -> Result<PathBuf> {
    if path.is_file() {
        return Ok(path.parent().map(Path::to_path_buf).unwrap_or_default());
    }
    if path.join("model.safetensors").is_file() {
        return Ok(path.to_path_buf());
    }
    if path.join("best").join("model.safetensors").is_file() {
        return Ok(path.join("best"));
    }
    if path.join("last.json").is_file() {
        return last(path);
    }
    bail!(
        "{}: not a checkpoint (expected a run folder with last.json or best/, a checkpoint folder, \
         or a model.safetensors file)",
        path.display()
    )
}

/// Reads a checkpoint's state.json.
pub fn read_state(dir: &Path) -> Result<TrainState> {
    let path = dir.join("state.json");
    let text = fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&text).with_context(|| format!("{}: not a radfuse training state", path.display()))
}

/// Writes `bytes` to `path` through a temporary file and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    fs::rename(&tmp, path).with_context(|| format!("renaming {} into place", tmp.display()))?;
    Ok(())
}
