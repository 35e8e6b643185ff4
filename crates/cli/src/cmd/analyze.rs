//! `radfuse analyze`: diagnostics of a trained model on a prepared split (the `detector`
//! crate's `analysis`): attention-gate values on and off objects per weather, anchor coverage
//! and recall by object size, and what each sensor shows of the objects (docs/FUSION_ANALYSIS.md).

use std::path::PathBuf;

use anyhow::Context as _;
use detector::{Checkpoint, analysis, evaluate};
use radiate_io::prepared::PreparedDataset;
use serde_json::json;

use crate::cmd::{refuse_existing, write_output};

/// Diagnose a trained model on a prepared split: the mid-fusion attention gates' values on
/// and off annotated objects per weather, the best IoU the anchors can reach per object size,
/// and recall at IoU 0.3 and 0.5 per object size. Writes one JSON file and prints a summary.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Prepared dataset folder.
    #[arg(long)]
    pub data: PathBuf,
    /// Run folder or checkpoint folder.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Split to analyse (default: the run's eval split).
    #[arg(long)]
    pub split: Option<String>,
    /// Output JSON file.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite the output if it exists.
    #[arg(long)]
    pub force: bool,
    /// Device: cpu or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Also measure anchor coverage for these anchor sizes (pixels, comma-separated, e.g.
    /// `8,16,24,32,64`), keeping the run's ratios and angles: what another anchor set would reach.
    #[arg(long, value_delimiter = ',')]
    pub anchor_sizes: Vec<f32>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    refuse_existing(&args.out, args.force)?;
    let ckpt = Checkpoint::open(&args.checkpoint)?;
    let cfg = trainer::TrainConfig::from_toml_str(&ckpt.state.config_toml)
        .with_context(|| format!("{}: saved config", ckpt.dir.display()))?;
    let dataset = PreparedDataset::open(&args.data)?;
    ckpt.check_data(&dataset)?;
    let split = args.split.clone().unwrap_or_else(|| cfg.data.eval_split.clone());
    let frames = dataset.split_frames(&split, false)?;
    let det = ckpt.load_detector(&detector::parse_device(&args.device)?)?;
    let gates = analysis::gate_statistics(&det, &dataset, &frames, false)?;
    let gates_blank = analysis::gate_statistics(&det, &dataset, &frames, true)?;
    let anchors = analysis::anchor_coverage(&cfg.head.rpn.anchors, det.backbone.stride(), &dataset, &frames);
    let alternative = if args.anchor_sizes.is_empty() {
        serde_json::Value::Null
    } else {
        let mut other = cfg.head.rpn.anchors.clone();
        other.sizes = args.anchor_sizes.clone();
        other.validate().map_err(|e| anyhow::Error::new(crate::cmd::UsageError(format!("--anchor-sizes: {e}"))))?;
        analysis::anchor_coverage(&other, det.backbone.stride(), &dataset, &frames)
    };
    let inference = evaluate::infer(&det, &dataset, &frames, cfg.data.batch_size)?;
    let recall = analysis::recall_by_size(&dataset, &inference);
    let signal = analysis::sensor_signal(&dataset, &frames)?;
    let report = json!({
        "checkpoint": ckpt.dir.display().to_string(), "split": split, "frames": frames.len(),
        "fusion": cfg.backbone.fusion, "gates": gates, "gates_with_blank_lidar": gates_blank, "anchor_coverage": anchors, "anchor_coverage_alternative": alternative,
        "recall_by_size": recall,
        "sensor_signal": signal,
    });
    write_output(&args.out, &serde_json::to_vec_pretty(&report)?)?;
    println!("{} on {split} ({} frames) -> {}", ckpt.dir.display(), frames.len(), args.out.display());
    for b in report["anchor_coverage"]["bins"].as_array().into_iter().flatten() {
        let r = report["recall_by_size"].as_array().and_then(|r| r.iter().find(|x| x["area_px2"] == b["area_px2"]));
        println!(
            "  area {:>9} px2: {:>5} boxes, best anchor IoU {:.3} (>=0.5: {:.0}%), recall@0.3 {:.3} @0.5 {:.3}",
            b["area_px2"].as_str().unwrap_or("?"),
            b["boxes"],
            b["mean_best_iou"].as_f64().unwrap_or(f64::NAN),
            100.0 * b["share_best_iou_0.5"].as_f64().unwrap_or(f64::NAN),
            r.and_then(|r| r["recall_0.3"].as_f64()).unwrap_or(f64::NAN),
            r.and_then(|r| r["recall_0.5"].as_f64()).unwrap_or(f64::NAN),
        );
    }
    for b in report["anchor_coverage_alternative"]["bins"].as_array().into_iter().flatten() {
        println!(
            "  with anchors {:?}: area {:>9} px2: best anchor IoU {:.3} (>=0.5: {:.0}%)",
            args.anchor_sizes,
            b["area_px2"].as_str().unwrap_or("?"),
            b["mean_best_iou"].as_f64().unwrap_or(f64::NAN),
            100.0 * b["share_best_iou_0.5"].as_f64().unwrap_or(f64::NAN),
        );
    }
    for (weather, v) in report["sensor_signal"].as_object().into_iter().flatten() {
        println!(
            "  {weather:>8}: Lidar sees {:.0}% of boxes ({:.1} cells each), radar contrast in boxes {:.2}x",
            100.0 * v["lidar_seen_share"].as_f64().unwrap_or(f64::NAN),
            v["lidar_cells_per_box"].as_f64().unwrap_or(f64::NAN),
            v["radar_contrast"].as_f64().unwrap_or(f64::NAN)
        );
    }
    if let Some(g) = report["gates"].as_object() {
        for (weather, v) in g {
            for gate in ["gate1", "gate2"] {
                let m = |v: &serde_json::Value, k: &str| {
                    v[gate][k]["mean"].as_f64().map_or("-".into(), |x| format!("{x:.3}"))
                };
                let blank = &report["gates_with_blank_lidar"][weather.as_str()];
                println!(
                    "  {weather:>8} {gate}: alpha on objects {}, off {} (BEV zeroed: {}, {})",
                    m(v, "on_object"),
                    m(v, "off_object"),
                    m(blank, "on_object"),
                    m(blank, "off_object")
                );
            }
        }
    }
    Ok(())
}
