//! `radfuse chart`: a line chart from a JSON description to PNG (the ablation runner's plots;
//! the format is `render::Chart`'s).

use std::path::PathBuf;

use anyhow::Context as _;

/// Draw a line chart described in JSON as PNG: `{"title", "x_label", "y_label", "x_range",
/// "y_range", "x_names", "series": [{"label", "points": [[x, y] | null, ...], "color": [r, g,
/// b]}]}` (every field optional; `null` breaks a line, a lone point is a dot).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The chart's JSON description.
    #[arg(long)]
    pub spec: PathBuf,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Width in pixels.
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    /// Height in pixels.
    #[arg(long, default_value_t = 450)]
    pub height: u32,
    /// Overwrite the output if it exists.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    crate::cmd::refuse_existing(&args.out, args.force)?;
    let max = render::MAX_VIEW_PX;
    if !(16..=max).contains(&args.width) || !(16..=max).contains(&args.height) {
        return crate::cmd::usage!("--width {} --height {}: expected 16..={max} pixels each", args.width, args.height);
    }
    let text = std::fs::read_to_string(&args.spec).with_context(|| format!("reading {}", args.spec.display()))?;
    let chart: render::Chart = serde_json::from_str(&text)
        .map_err(|e| anyhow::Error::new(crate::cmd::UsageError(format!("{}: {e}", args.spec.display()))))?;
    chart.save_png(&args.out, args.width, args.height).with_context(|| format!("writing {}", args.out.display()))?;
    println!("{}", args.out.display());
    Ok(())
}
