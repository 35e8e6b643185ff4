//! The subcommands of `radfuse`, one module each, and the exit-code policy they share.

/// `radfuse analyze`: gate values, anchor coverage and recall by size of a trained model.
pub mod analyze;
/// `radfuse bev`: a Lidar CSV to a BEV PNG.
pub mod bev;
/// `radfuse chart`: a line chart from JSON to PNG.
pub mod chart;
/// `radfuse convert`: RADIATE annotations to COCO / DOTA / mmrotate ground truth.
pub mod convert;
/// `radfuse detect`: a trained model run on a raw RADIATE sequence.
pub mod detect;
/// `radfuse eval`: COCO evaluation of detections against ground truth, or of a model on a
/// prepared split.
pub mod eval;
/// `radfuse inspect`: a sequence's frames, sync, Lidar counts and objects.
pub mod inspect;
/// `radfuse model`: the backbone's blocks, parameters, shapes and FLOPs.
pub mod model;
/// `radfuse prepare`: RADIATE sequences to a prepared (memory-mappable) dataset.
pub mod prepare;
/// `radfuse render`: a radar frame with Lidar points and boxes, or a prepared frame, as PNG.
pub mod render;
/// `radfuse synth`: synthetic RADIATE sequences.
pub mod synth;
/// `radfuse synth-report`: synthetic against real sequences on named realism statistics.
pub mod synth_report;
/// `radfuse train`: train the detector on a prepared dataset.
pub mod train;

use std::error::Error;

/// Exit code for an error: 2 when a cause in its chain is the user's input being wrong (a
/// library error about a file, a field or a value the user gave, or a flag the command
/// rejected), 1 for any other failure.
pub fn exit_code(err: &anyhow::Error) -> u8 {
    if err.chain().any(is_bad_input) { 2 } else { 1 }
}

/// Whether one cause is about the user's input. Each library says so of its own errors.
fn is_bad_input(cause: &(dyn Error + 'static)) -> bool {
    if let Some(e) = cause.downcast_ref::<radiate_io::Error>() {
        return e.is_bad_input();
    }
    if let Some(e) = cause.downcast_ref::<radiate_io::prepared::PreparedError>() {
        return e.is_bad_input();
    }
    if let Some(e) = cause.downcast_ref::<::prepare::PrepareError>() {
        return e.is_bad_input();
    }
    if let Some(e) = cause.downcast_ref::<radiate_synth::SynthError>() {
        return matches!(e, radiate_synth::SynthError::Config(_));
    }
    if let Some(e) = cause.downcast_ref::<radiate_synth::realism::RealismError>() {
        return e.is_bad_input();
    }
    if let Some(e) = cause.downcast_ref::<detector::DetectorError>() {
        return e.is_bad_input();
    }
    if let Some(e) = cause.downcast_ref::<trainer::TrainError>() {
        return e.is_bad_input();
    }
    if let Some(e) = cause.downcast_ref::<rpn_obb::RpnError>() {
        return matches!(e, rpn_obb::RpnError::Config(_) | rpn_obb::RpnError::Toml(_));
    }
    cause.is::<UsageError>()
        || cause.is::<coco_eval::CocoError>()
        || cause.is::<coco_eval::EvalError>()
        || cause.is::<fusion_net::ConfigError>()
        || cause.is::<lidar_bev::BevError>()
        // Parse errors of the TOML files a user gives (synth, BEV configs).
        || cause.is::<toml::de::Error>()
}

/// A flag value or a combination of flags the command itself rejects.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// `Err(UsageError)` with a formatted message, as an `anyhow::Result`.
macro_rules! usage {
    ($($arg:tt)*) => {
        Err(anyhow::Error::new($crate::cmd::UsageError(format!($($arg)*))))
    };
}
pub(crate) use usage;

/// Refuses to write over an existing `path` unless the user passed `--force`.
pub fn refuse_existing(path: &std::path::Path, force: bool) -> anyhow::Result<()> {
    if !force && path.exists() {
        return usage!("{} already exists; pass --force to overwrite it, or choose another output", path.display());
    }
    Ok(())
}

/// Writes `bytes` to `path` atomically, naming the path on failure.
pub fn write_output(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    use anyhow::Context as _;
    radiate_io::atomic::write_atomic(path, bytes).with_context(|| format!("writing {}", path.display()))
}
