//! `radfuse bev`: one Lidar CSV to a three-channel BEV PNG (R occupancy, G height, B intensity)
//! on the radar grid (docs/LIDAR_BEV.md).

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use lidar_bev::{BevConfig, FogConfig, fog_rng, rasterise, simulate_fog};
use prepare::to_bev_points;

/// Rasterise a RADIATE Lidar CSV into a bird's-eye-view PNG aligned with the radar Cartesian
/// image: R = occupancy (255/0), G = max height (z from -1.5 m to 2.5 m over 0..255), B = max
/// intensity. Defaults: the RADIATE SDK's 1152x1152 grid of 0.1736 m, ground removal at -1.5 m.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The Lidar CSV (`x,y,z,intensity,ring` per line, no header).
    pub lidar: PathBuf,
    /// Output PNG (8-bit RGB).
    #[arg(long)]
    pub out: PathBuf,
    /// TOML file with BEV settings (fields of `BevConfig`: grid, width, height, cell_m,
    /// origin_col, origin_row, remove_ground, ground_thresh_m, height_min_m, height_range_m,
    /// ego_radius_m, [extrinsic]); missing fields keep their defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Simulate fog with this extinction coefficient (1/m; MVDNet evaluates at 0.05) first.
    #[arg(long)]
    pub fog_beta: Option<f32>,
    /// Seed of the fog simulation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Overwrite the output if it exists.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    crate::cmd::refuse_existing(&args.out, args.force)?;
    let cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            let cfg: BevConfig = toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
            cfg.validate().with_context(|| format!("checking {}", path.display()))?;
            cfg
        }
        None => BevConfig::default(),
    };
    let points = radiate_io::read_lidar_csv(&args.lidar)?;
    let mut points = to_bev_points(&points);
    if let Some(beta) = args.fog_beta {
        points = simulate_fog(&points, beta, &FogConfig::default(), &mut fog_rng(args.seed));
    }
    let bev = rasterise(&points, &cfg);
    write_rgb_png(&args.out, bev.width as u32, bev.height as u32, &bev.to_rgb())?;
    let occupied = bev.occupancy().iter().filter(|&&v| v != 0).count();
    println!(
        "{}: {} points, {} occupied cells of {}x{} -> {}",
        args.lidar.display(),
        points.len(),
        occupied,
        bev.width,
        bev.height,
        args.out.display()
    );
    Ok(())
}

/// Writes interleaved 8-bit RGB as a PNG.
fn write_rgb_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> anyhow::Result<()> {
    let mut png = std::io::Cursor::new(Vec::new());
    image::RgbImage::from_raw(width, height, rgb.to_vec())
        .context("BEV buffer size")?
        .write_to(&mut png, image::ImageFormat::Png)
        .with_context(|| format!("encoding {}", path.display()))?;
    crate::cmd::write_output(path, &png.into_inner())
}
