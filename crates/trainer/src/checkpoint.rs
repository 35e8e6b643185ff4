//! Writing checkpoints (the format and its reading are `detector::checkpoint`'s): model
//! weights, optimiser state, the weight average and the training state, each checkpoint
//! written under a `.tmp-` name and renamed into place, `last.json` replaced by rename, so a
//! killed run leaves the previous checkpoint intact; `best.json` is a pointer replaced the same
//! way.

use std::fs;
use std::path::{Path, PathBuf};

use candle_nn::VarMap;
use detector::TrainState;
use detector::checkpoint::{AVERAGE_FILE, BEST_FILE, LAST_FILE, MODEL_FILE, OPTIMIZER_FILE, STATE_FILE};

use crate::average::WeightAverage;
use crate::error::{Result, write_err};
use crate::optim::Optimizer;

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
    fs::create_dir_all(&checkpoints).map_err(write_err(&checkpoints))?;
    let tmp = checkpoints.join(format!(".tmp-{dir_name}"));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(write_err(&tmp))?;
    }
    fs::create_dir_all(&tmp).map_err(write_err(&tmp))?;
    vars.save(tmp.join(MODEL_FILE))?;
    opt.save(&tmp.join(OPTIMIZER_FILE))?;
    let mut state = state.clone();
    state.average_count = None;
    if let Some(avg) = average.filter(|a| a.count > 0) {
        avg.save(&tmp.join(AVERAGE_FILE))?;
        state.average_count = Some(avg.count);
    }
    let state_path = tmp.join(STATE_FILE);
    fs::write(&state_path, serde_json::to_vec_pretty(&state).expect("a state always serialises"))
        .map_err(write_err(&state_path))?;
    // Everything on disk before the rename makes the folder look complete.
    for entry in fs::read_dir(&tmp).map_err(write_err(&tmp))? {
        let path = entry.map_err(write_err(&tmp))?.path();
        fs::File::open(&path).and_then(|f| f.sync_all()).map_err(write_err(&path))?;
    }
    let final_dir = checkpoints.join(&dir_name);
    if final_dir.exists() {
        fs::remove_dir_all(&final_dir).map_err(write_err(&final_dir))?;
    }
    fs::rename(&tmp, &final_dir).map_err(write_err(&final_dir))?;
    radiate_io::atomic::sync_parent(&final_dir);
    let pointer = serde_json::json!({ "checkpoint": format!("checkpoints/{dir_name}") });
    write_atomic(&run.join(LAST_FILE), &serde_json::to_vec_pretty(&pointer).expect("JSON serialises"))?;
    Ok(final_dir)
}

/// Points `RUN/best.json` at checkpoint `dir` (a folder under `RUN/checkpoints/`), atomically:
/// there is always a best checkpoint once one was marked, never a half-written one.
pub fn mark_best(run: &Path, dir: &Path) -> Result<()> {
    let rel = dir.strip_prefix(run).unwrap_or(dir);
    let pointer = serde_json::json!({ "checkpoint": rel.to_string_lossy() });
    write_atomic(&run.join(BEST_FILE), &serde_json::to_vec_pretty(&pointer).expect("JSON serialises"))
}

/// Writes `bytes` to `path` atomically (`radiate_io::atomic`).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    radiate_io::atomic::write_atomic(path, bytes).map_err(write_err(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn best_is_a_pointer_replaced_in_one_step() {
        let run = tempfile::tempdir().unwrap();
        let read =
            || -> serde_json::Value { serde_json::from_slice(&fs::read(run.path().join(BEST_FILE)).unwrap()).unwrap() };
        mark_best(run.path(), &run.path().join("checkpoints/iter_0000002")).unwrap();
        assert_eq!(read()["checkpoint"], "checkpoints/iter_0000002");
        mark_best(run.path(), &run.path().join("checkpoints/iter_0000004")).unwrap();
        assert_eq!(read()["checkpoint"], "checkpoints/iter_0000004");
        // No temporary file is left beside it.
        let names: Vec<_> = fs::read_dir(run.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from(BEST_FILE)]);
    }
}
