//! `radfuse detect`: runs a trained detector on every radar frame of a raw RADIATE sequence
//! (the `detector` crate prepares each frame as the training data was), and writes COCO results,
//! RADIATE-annotation-style JSON and rendered PNGs of detections against ground truth.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;
use detector::{Checkpoint, FrameDetections, SequenceEvent, detect_sequence};
use radiate_io::{Class, Sequence};
use render::{Scene, SceneBox, draw_scene};

use crate::cmd::{usage, write_output};

/// Detect objects in a raw RADIATE sequence with a trained model.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Trained model: a run folder (its best checkpoint, else its last), a checkpoint folder or
    /// its model.safetensors.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// A RADIATE sequence folder (meta.json, Navtech_Cartesian/, velo_lidar/, timestamps).
    #[arg(long)]
    pub sequence: PathBuf,
    /// Output folder: detections_coco.json, detections_radiate.json, frames/NNNNNN.png.
    #[arg(long)]
    pub out: PathBuf,
    /// Render one PNG every this many frames (0 = none).
    #[arg(long, default_value_t = 1)]
    pub render_every: usize,
    /// Device: cpu or cuda:N.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Keep the detections that overlap the ego vehicle's outline (dropped by default: RADIATE
    /// never annotates the ego; `detector::evaluate::drop_inside_ego`).
    #[arg(long)]
    pub keep_ego: bool,
    /// Replace the outputs of an earlier run in --out (its JSON files and frames/*.png are
    /// deleted first, so no stale frame remains).
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let ckpt = Checkpoint::open(&args.checkpoint)?;
    let seq = Sequence::open(&args.sequence)?;
    let device = detector::parse_device(&args.device)?;
    let mut det = ckpt.load_detector(&device)?;
    det.ego_exclusion = !args.keep_ego;
    let frames_dir = args.out.join("frames");
    clear_earlier_run(&args.out, &frames_dir, args.force)?;
    std::fs::create_dir_all(&frames_dir).with_context(|| format!("creating {}", frames_dir.display()))?;
    let name = seq.meta().name.clone();
    let started = Instant::now();
    let mut k = 0usize;
    let mut render_error = None;
    let result = detect_sequence(&det, &ckpt, &seq, &mut |event| {
        match event {
            SequenceEvent::Skipped { radar_frame, reason } => {
                eprintln!("{name} radar frame {radar_frame}: skipped: {reason}");
            }
            SequenceEvent::Frame(frame) => {
                if args.render_every > 0 && k % args.render_every == 0 && render_error.is_none() {
                    render_error = render_frame(&seq, frame, &ckpt, &frames_dir).err();
                }
            }
        }
        k += 1;
        Ok(())
    });
    let detections = result?;
    if let Some(e) = render_error {
        return Err(e);
    }
    let secs = started.elapsed().as_secs_f64();
    write_output(&args.out.join(COCO_FILE), &serde_json::to_vec(&detections.coco_json())?)?;
    write_output(&args.out.join(RADIATE_FILE), &serde_json::to_vec_pretty(&detections.radiate_json())?)?;
    println!(
        "{name}: {} frames, {} detections, {} skipped, {:.2} frames/s (prepare + detect{}) -> {}",
        detections.frames.len(),
        detections.count(),
        detections.skipped.len(),
        detections.frames.len() as f64 / secs.max(1e-9),
        if args.render_every > 0 { " + render" } else { "" },
        args.out.display()
    );
    Ok(())
}

const COCO_FILE: &str = "detections_coco.json";
const RADIATE_FILE: &str = "detections_radiate.json";

/// Refuses an --out that holds an earlier run's outputs, or with `force` deletes them (the two
/// JSON files and the `NNNNNN.png` frames; nothing else).
fn clear_earlier_run(out: &std::path::Path, frames_dir: &std::path::Path, force: bool) -> anyhow::Result<()> {
    let pngs: Vec<std::path::PathBuf> = std::fs::read_dir(frames_dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                    name.len() == 10 && name.ends_with(".png") && name[..6].bytes().all(|b| b.is_ascii_digit())
                })
                .collect()
        })
        .unwrap_or_default();
    let jsons: Vec<std::path::PathBuf> =
        [COCO_FILE, RADIATE_FILE].iter().map(|f| out.join(f)).filter(|p| p.exists()).collect();
    if jsons.is_empty() && pngs.is_empty() {
        return Ok(());
    }
    if !force {
        return usage!(
            "{} holds the outputs of an earlier detect run ({} files); pass --force to replace them, or choose another \
             --out",
            out.display(),
            jsons.len() + pngs.len()
        );
    }
    for path in jsons.iter().chain(&pngs) {
        std::fs::remove_file(path).with_context(|| format!("removing {}", path.display()))?;
    }
    Ok(())
}

/// Draws one frame's detections (in the car colour) over its ground truth (in the pedestrian
/// colour) to `frames_dir/NNNNNN.png`.
fn render_frame(
    seq: &Sequence,
    frame: &FrameDetections,
    ckpt: &Checkpoint,
    frames_dir: &std::path::Path,
) -> anyhow::Result<()> {
    let image = radiate_io::read_radar_cartesian(&seq.radar_cartesian_path(frame.radar_frame))?;
    let gt: Vec<SceneBox> = seq
        .objects(frame.radar_frame)
        .iter()
        .map(|o| SceneBox { bbox: o.bbox, class: Class::Pedestrian, label: "gt".into() })
        .collect();
    let n_gt = gt.len();
    let dets =
        frame.detections.iter().map(|d| SceneBox { bbox: d.bbox, class: Class::Car, label: format!("{:.2}", d.score) });
    let scene = Scene {
        radar: image,
        points: Vec::new(),
        boxes: gt.into_iter().chain(dets).collect(),
        caption: vec![
            format!("{} radar frame {:06}", seq.meta().name, frame.radar_frame),
            format!("{} detections (score)", frame.detections.len()),
            format!("{n_gt} annotated objects (gt)"),
            format!("model {}", ckpt.dir.display()),
        ],
        // Detections are drawn in the car colour and ground truth in the pedestrian colour; the
        // legend names them as such, not as those classes.
        legend: Some(vec![("detection".into(), Class::Car), ("ground truth".into(), Class::Pedestrian)]),
    };
    let path = frames_dir.join(format!("{:06}.png", frame.radar_frame));
    draw_scene(&scene, None).save_png(&path).with_context(|| format!("writing {}", path.display()))
}
