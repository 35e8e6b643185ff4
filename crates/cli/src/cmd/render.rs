//! `radfuse render`: one radar frame as a PNG, with its synchronised Lidar points (coloured by
//! height), the annotated oriented boxes (class-coloured, with a heading mark) and a legend; or,
//! for a prepared dataset, one frame's radar, BEV and overlay panels (the `render` crate draws).

use std::path::PathBuf;

use anyhow::Context as _;
use radiate_io::prepared::PreparedDataset;
use radiate_io::{SdkConfig, Sequence, SyncConfig};
use render::{Crop, Scene, SceneLayers, draw_prepared_frame, draw_scene};

use crate::cmd::{refuse_existing, usage};

/// Draw one radar frame of a RADIATE sequence with the synchronised Lidar points (small dots
/// coloured by height) and the annotated oriented boxes (class-coloured; the thick edge and the
/// tick from the centre mark the front, h runs along the object's length) over it, plus a
/// legend panel on the right.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The sequence folder, or a prepared dataset folder (one with `dataset.json`, written by
    /// `radfuse prepare`): then the frame's radar plane, Lidar BEV and boxes are drawn side by
    /// side and overlaid.
    pub sequence: PathBuf,
    /// Radar frame number (as in `Navtech_Cartesian/NNNNNN.png`); for a prepared dataset, the
    /// frame's index in its flat frame list (0-based).
    #[arg(long)]
    pub frame: u32,
    /// Output PNG (8-bit RGB).
    #[arg(long)]
    pub out: PathBuf,
    /// Override the Lidar sync offset in seconds (default: config.yaml `sync.lidar`, else 0.25).
    #[arg(long)]
    pub lidar_offset: Option<f64>,
    /// Leave the Lidar points out.
    #[arg(long)]
    pub no_lidar: bool,
    /// Leave the boxes out.
    #[arg(long)]
    pub no_boxes: bool,
    /// Show only the radar-image region `COL,ROW,WIDTH,HEIGHT` (pixels), enlarged by --zoom.
    #[arg(long)]
    pub crop: Option<Crop>,
    /// Enlargement of the --crop region (integer).
    #[arg(long, default_value_t = 2)]
    pub zoom: u32,
    /// Overwrite the output if it exists.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    refuse_existing(&args.out, args.force)?;
    let view = args.crop.map(|c| (c, args.zoom.clamp(1, 16)));
    if let Some((c, zoom)) = view
        && (u64::from(c.width) * u64::from(zoom) > u64::from(render::MAX_VIEW_PX)
            || u64::from(c.height) * u64::from(zoom) > u64::from(render::MAX_VIEW_PX))
    {
        return usage!(
            "--crop {}x{} at --zoom {zoom} makes a view over {} pixels a side; crop less or zoom less",
            c.width,
            c.height,
            render::MAX_VIEW_PX
        );
    }
    if args.sequence.join("dataset.json").is_file() {
        return run_prepared(&args, view);
    }
    let seq =
        Sequence::open(&args.sequence).with_context(|| format!("opening sequence {}", args.sequence.display()))?;
    let mut sync = SyncConfig::from(SdkConfig::for_sequence(&args.sequence)?.0.sync);
    if let Some(offset) = args.lidar_offset {
        sync.lidar_offset_s = offset;
        sync.validate(std::path::Path::new("--lidar-offset"))?;
    }
    let layers = SceneLayers { lidar: !args.no_lidar, boxes: !args.no_boxes };
    let scene = Scene::from_sequence(&seq, args.frame, &sync, layers)?;
    let canvas = draw_scene(&scene, view);
    canvas.save_png(&args.out).with_context(|| format!("writing {}", args.out.display()))?;
    println!(
        "{}: {} Lidar points, {} boxes -> {}",
        args.sequence.display(),
        scene.points.len(),
        scene.boxes.len(),
        args.out.display()
    );
    Ok(())
}

/// Frame `--frame` (the flat index, `PreparedDataset::frame`) of a prepared dataset.
fn run_prepared(args: &Args, view: Option<(Crop, u32)>) -> anyhow::Result<()> {
    let dir = &args.sequence;
    let ds = PreparedDataset::open(dir).with_context(|| format!("opening {}", dir.display()))?;
    let index = args.frame as usize;
    if index >= ds.len() {
        return usage!(
            "--frame {index}: the prepared dataset {} has {} frames (0..{})",
            dir.display(),
            ds.len(),
            ds.len()
        );
    }
    ds.verify_frame(index)?;
    let frame = ds.frame(index);
    let canvas = draw_prepared_frame(&frame, ds.grid(), view, !args.no_boxes);
    canvas.save_png(&args.out).with_context(|| format!("writing {}", args.out.display()))?;
    let m = frame.meta;
    println!(
        "{} frame {index} ({} {:06}): {} objects -> {}",
        dir.display(),
        m.sequence,
        m.radar_frame,
        m.objects.len(),
        args.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_frame_is_bad_input() {
        let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../radiate-io/tests/fixtures/tiny_foggy");
        let out = tempfile::tempdir().unwrap();
        let args = Args {
            sequence: fixture,
            // Listed in Navtech_Cartesian.txt, but its PNG was not vendored.
            frame: 2,
            out: out.path().join("r.png"),
            lidar_offset: None,
            no_lidar: false,
            no_boxes: false,
            crop: None,
            zoom: 2,
            force: false,
        };
        let err = run(args).unwrap_err();
        assert_eq!(crate::cmd::exit_code(&err), 2);
        assert!(err.to_string().contains("no radar Cartesian frame 2"), "{err}");
    }
}
