//! `radfuse eval`: COCO evaluation of a detections file against a ground-truth file, exactly as
//! pycocotools (bbox) or detectron2's RotatedCOCOeval (rotated), plus per-category AP, AP at any
//! IoU thresholds, VOC/DOTA AP, breakdowns by image attribute and precision-recall curves.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use coco_eval::{CocoDt, CocoGt, EvalResult, Evaluator, IouType, Params, STAT_NAMES, VocMethod};
use detector::{Checkpoint, evaluate};
use radiate_io::prepared::PreparedDataset;
use serde_json::{Value, json};
use trainer::TrainConfig;

use crate::cmd::{refuse_existing, usage, write_output};

/// Evaluate detections against COCO ground truth (pycocotools' 12 numbers and more).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Ground truth in COCO format: images, annotations (id >= 1, image_id, category_id, bbox,
    /// area, iscrowd), categories.
    #[arg(long, value_name = "GT.json", requires = "dt")]
    pub gt: Option<PathBuf>,
    /// Detections in COCO results format: a JSON array of {image_id, category_id, bbox, score}.
    #[arg(long, value_name = "DT.json", requires = "gt")]
    pub dt: Option<PathBuf>,
    /// Box layout and overlap: `bbox` = [x, y, w, h] with pycocotools' IoU; `rotated` =
    /// [cx, cy, w, h, angle_deg] with detectron2's rotated IoU (RotatedCOCOeval).
    #[arg(long, value_enum, default_value = "bbox")]
    pub iou_type: IouTypeArg,
    /// Print JSON ({"stats": [12 fractions], "per_category": {...}, ...}) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// IoU thresholds, comma-separated (default pycocotools' 0.50:0.05:0.95; MVDNet reports
    /// 0.5,0.65,0.8). Stats that need a missing threshold are -1.
    #[arg(long, value_delimiter = ',', value_name = "T1,T2,...")]
    pub iou_thrs: Option<Vec<f64>>,
    /// Evaluate only images that hold ground truth (the RADIATE baseline drops frames without
    /// objects).
    #[arg(long)]
    pub drop_images_without_gt: bool,
    /// Also report VOC/DOTA AP at IoU > 0.5 (11-point and all-point), as RADIATE's authors quote.
    #[arg(long)]
    pub voc: bool,
    /// Also evaluate each group of images sharing a value of this COCO `images[i]` key (e.g.
    /// `weather`, `sequence`).
    #[arg(long, value_name = "KEY")]
    pub breakdown: Option<String>,
    /// Write precision-recall curves (COCO-interpolated, area all, maxDets 100) as CSV.
    #[arg(long, value_name = "FILE.csv")]
    pub pr_csv: Option<PathBuf>,
    /// Draw the precision-recall curves at IoU 0.5 (or the first threshold) as PNG.
    #[arg(long, value_name = "FILE.png")]
    pub pr_png: Option<PathBuf>,
    /// The model-evaluation mode (--data, --split, --checkpoint, --out).
    #[command(flatten)]
    pub model: ModelArgs,
    /// Overwrite output files that exist (--pr-csv, --pr-png, or --out's files).
    #[arg(long)]
    pub force: bool,
}

/// `--iou-type` values.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum IouTypeArg {
    /// Axis-aligned [x, y, w, h].
    Bbox,
    /// Oriented [cx, cy, w, h, angle_deg].
    Rotated,
}

impl From<IouTypeArg> for IouType {
    fn from(a: IouTypeArg) -> Self {
        match a {
            IouTypeArg::Bbox => IouType::Bbox,
            IouTypeArg::Rotated => IouType::Rotated,
        }
    }
}

/// Runs `radfuse eval`.
pub fn run(args: Args) -> Result<()> {
    if args.model.data.is_some() {
        return run_model(&args.model, args.drop_images_without_gt, args.force);
    }
    match (&args.gt, &args.dt) {
        (Some(gt), Some(dt)) => {
            let report = eval_files(gt, dt, &args)?;
            print!("{report}");
            Ok(())
        }
        _ => usage!("radfuse eval needs --gt GT.json and --dt DT.json, or --data PREPARED --checkpoint RUN --out DIR"),
    }
}

/// The GT/DT mode: loads both files, evaluates, writes the optional CSV/PNG and returns what to
/// print (the table or the JSON document).
pub fn eval_files(gt_path: &Path, dt_path: &Path, args: &Args) -> Result<String> {
    for path in [&args.pr_csv, &args.pr_png].into_iter().flatten() {
        refuse_existing(path, args.force)?;
    }
    let iou_type = IouType::from(args.iou_type);
    let gt_text = read_input(gt_path, "ground truth")?;
    let gt = CocoGt::from_json_str(&gt_text, &gt_path.display().to_string(), iou_type)?;
    drop(gt_text);
    let dt_text = read_input(dt_path, "detections")?;
    let dt = CocoDt::from_json_str(&dt_text, &dt_path.display().to_string(), iou_type)?;
    drop(dt_text);
    let mut params = Params::new(iou_type);
    if let Some(thrs) = &args.iou_thrs {
        params = params.with_iou_thrs(thrs);
    }
    params.drop_images_without_gt = args.drop_images_without_gt;
    let evaluator = Evaluator::new(&gt, &dt, params)?;
    let evals = evaluator.evaluate_images();
    let result = evaluator.accumulate(&evals, None);
    let voc =
        args.voc.then(|| (evaluator.voc_ap(0.5, VocMethod::ElevenPoint), evaluator.voc_ap(0.5, VocMethod::AllPoint)));
    let breakdown = args.breakdown.as_ref().map(|key| (key.clone(), evaluator.breakdown(&evals, key)));
    if let Some(path) = &args.pr_csv {
        write_output(path, result.pr_curve_csv().as_bytes())?;
    }
    if let Some(path) = &args.pr_png {
        render::pr_chart(&result).save_png(path, 800, 600).with_context(|| format!("writing {}", path.display()))?;
    }
    if args.json {
        let mut doc = json_report(&result);
        if let Some((eleven, all)) = &voc {
            let per_cat = |v: &[coco_eval::VocClassAp]| -> Value {
                v.iter().map(|c| (c.name.clone(), json!(c.ap))).collect::<serde_json::Map<_, _>>().into()
            };
            doc["voc_ap50"] = json!({"eleven_point": per_cat(eleven), "all_point": per_cat(all)});
        }
        if let Some((key, groups)) = &breakdown {
            let by_value: serde_json::Map<String, Value> =
                groups.iter().map(|(v, r)| (v.clone(), json_report(r))).collect();
            doc["breakdown"] = json!({ "key": key, "groups": by_value });
        }
        Ok(serde_json::to_string_pretty(&doc)? + "\n")
    } else {
        let mut out = result.summarize_text();
        out.push('\n');
        out.push_str(&per_category_table(&result));
        if let Some((eleven, all)) = &voc {
            out.push_str("\nVOC/DOTA AP at IoU > 0.5\n");
            writeln!(out, "{:<24} {:>8} {:>10} {:>10}", "category", "n_gt", "11-point", "all-point")?;
            for (e, a) in eleven.iter().zip(all) {
                writeln!(out, "{:<24} {:>8} {:>10} {:>10}", e.name, e.n_gt, fmt_opt(e.ap), fmt_opt(a.ap))?;
            }
        }
        if let Some((key, groups)) = &breakdown {
            writeln!(out, "\nBreakdown by images[].{key}")?;
            writeln!(out, "{:<24} {:>8} {:>8} {:>8} {:>8}", "value", "images", "AP", "AP50", "AR100")?;
            for (value, r) in groups {
                writeln!(
                    out,
                    "{:<24} {:>8} {:>8.4} {:>8.4} {:>8.4}",
                    value,
                    r.img_ids.len(),
                    r.stats[0],
                    r.stats[1],
                    r.stats[8]
                )?;
            }
        }
        Ok(out)
    }
}

fn fmt_opt(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |x| format!("{x:.4}"))
}

/// The `--json` document for one result.
fn json_report(r: &EvalResult) -> Value {
    let per_category: serde_json::Map<String, Value> = r
        .per_category
        .iter()
        .map(|c| {
            (
                c.name.clone(),
                json!({"id": c.id, "n_gt": c.n_gt, "n_dt": c.n_dt, "ap": c.ap, "ap50": c.ap50, "ap75": c.ap75, "ar": c.ar, "ap_per_iou": c.ap_per_iou}),
            )
        })
        .collect();
    json!({
        "stats": r.stats,
        "stat_names": STAT_NAMES,
        "per_category": per_category,
        "iou_type": r.params.iou_type,
        "iou_thrs": r.params.iou_thrs,
        "ap_per_iou": r.ap_per_iou(),
        "n_images": r.img_ids.len(),
    })
}

fn per_category_table(r: &EvalResult) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<24} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "category", "n_gt", "n_dt", "AP", "AP50", "AP75", "AR"
    );
    for c in &r.per_category {
        let _ = writeln!(
            out,
            "{:<24} {:>8} {:>8} {:>8.4} {:>8.4} {:>8.4} {:>8.4}",
            c.name, c.n_gt, c.n_dt, c.ap, c.ap50, c.ap75, c.ar
        );
    }
    if r.params.iou_thrs.len() != 10 || r.params.iou_thrs.first() != Some(&0.5) {
        let _ = writeln!(out, "AP per IoU threshold (all categories):");
        for (t, ap) in r.ap_per_iou() {
            let _ = writeln!(out, "  AP@{t:.2} = {ap:.4}");
        }
    }
    out
}

/// A file the user named, read as text; a missing or unreadable one is bad input.
fn read_input(path: &Path, what: &str) -> Result<String> {
    std::fs::read_to_string(path)
        .map_err(|e| anyhow::Error::new(crate::cmd::UsageError(format!("reading {what} {}: {e}", path.display()))))
}

/// The model-evaluation flags of `radfuse eval`.
#[derive(clap::Args, Debug, Default)]
pub struct ModelArgs {
    /// Prepared dataset to evaluate on (with --checkpoint and --out).
    #[arg(long, conflicts_with_all = ["gt", "dt"], requires_all = ["checkpoint", "out"])]
    pub data: Option<PathBuf>,
    /// Split of the prepared dataset: a meta.json set (test, train_good_weather, ...) or
    /// good_weather / good_and_bad_weather. Default: the run's data.eval_split.
    #[arg(long)]
    pub split: Option<String>,
    /// Trained model: a run folder (its best checkpoint, else its last), a checkpoint folder or
    /// its model.safetensors.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Output folder: metrics.json, detections.json (COCO results), gt.json (COCO ground truth),
    /// pr.csv, pr.png.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Device: cpu or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Keep the detections that overlap the ego vehicle's outline (dropped by default: RADIATE
    /// never annotates the ego; `detector::evaluate::drop_inside_ego`).
    #[arg(long)]
    pub keep_ego: bool,
}

/// The files `--data` mode writes into `--out`.
const MODEL_OUTPUTS: [&str; 5] = ["metrics.json", "detections.json", "gt.json", "pr.csv", "pr.png"];

/// `--data` mode: runs the checkpoint on a split of a prepared dataset, writes the outputs and
/// prints the paper's table layout.
fn run_model(args: &ModelArgs, drop_images_without_gt: bool, force: bool) -> Result<()> {
    let (Some(data), Some(ckpt), Some(out)) = (&args.data, &args.checkpoint, &args.out) else {
        return usage!("radfuse eval --data needs --checkpoint and --out");
    };
    for name in MODEL_OUTPUTS {
        refuse_existing(&out.join(name), force)?;
    }
    let ckpt = Checkpoint::open(ckpt)?;
    let cfg = TrainConfig::from_toml_str(&ckpt.state.config_toml)
        .with_context(|| format!("{}: saved config", ckpt.dir.display()))?;
    let dataset = PreparedDataset::open(data)?;
    ckpt.check_data(&dataset)?;
    let split = args.split.clone().unwrap_or_else(|| cfg.data.eval_split.clone());
    let frames = dataset.split_frames(&split, drop_images_without_gt)?;
    let device = detector::parse_device(&args.device)?;
    let mut det = ckpt.load_detector(&device)?;
    det.ego_exclusion = !args.keep_ego;
    let inference = evaluate::infer(&det, &dataset, &frames, cfg.data.batch_size)?;
    let ev = evaluate::evaluate(&dataset, &inference, drop_images_without_gt)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut metrics = ev.to_json();
    metrics["split"] = json!(split);
    metrics["frames"] = json!(frames.len());
    metrics["frames_per_second"] = json!(inference.fps);
    metrics["checkpoint"] = json!(ckpt.dir.display().to_string());
    metrics["peak_rss_bytes"] = json!(detector::machine::peak_rss_bytes());
    write_output(&out.join("metrics.json"), &serde_json::to_vec_pretty(&metrics)?)?;
    evaluate::write_coco_results(&inference, &out.join("detections.json"))?;
    evaluate::write_coco_gt(&dataset, &frames, &out.join("gt.json"))?;
    write_output(&out.join("pr.csv"), ev.overall.pr_curve_csv().as_bytes())?;
    render::pr_chart(&ev.overall).save_png(&out.join("pr.png"), 800, 600).context("writing pr.png")?;
    let title = format!("{} on {} ({} frames, {:.1} frames/s)", ckpt.dir.display(), split, frames.len(), inference.fps);
    println!("{}", ev.table(&title));
    Ok(())
}
