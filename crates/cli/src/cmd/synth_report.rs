//! `radfuse synth-report`: the realism report, synthetic sequences against real RADIATE ones on
//! named radar and Lidar statistics (docs/SYNTHETIC.md, "Realism report").

use std::path::PathBuf;

use anyhow::Context as _;
use radiate_synth::realism::{self, RealismConfig};

/// Compare synthetic sequences with real RADIATE sequences on named statistics (radar background,
/// speckle, bright and linear structure, range profile, object contrast, objects per frame; Lidar
/// points, ranges, rings, elevation, intensity): prints real, synthetic and their ratio.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Real RADIATE sequence, or a folder of sequences (repeatable).
    #[arg(long, required = true)]
    pub real: Vec<PathBuf>,
    /// Synthetic sequence, or a folder of sequences (repeatable; `radfuse synth --out`).
    #[arg(long, required = true)]
    pub synth: Vec<PathBuf>,
    /// Radar frames measured per sequence, evenly spaced (default 12).
    #[arg(long)]
    pub frames: Option<usize>,
    /// TOML file with every `RealismConfig` field (thresholds); --frames overrides it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Write the whole report (config, both measurements, rows) as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Compare the real sequences only with the synthetic sequences of the same kinds (meta.json
    /// `type`: a foggy real sample with the synthetic fog sequences).
    #[arg(long)]
    pub same_weather: bool,
    /// After the pooled table, one column of ratios per kind of synthetic sequence (meta.json
    /// `type`), each kind against the real sequences alone; with --out the JSON gains
    /// `by_kind: {kind: report}`.
    #[arg(long)]
    pub by_kind: bool,
    /// Overwrite --out if it exists.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            toml::from_str::<RealismConfig>(&text).with_context(|| format!("parsing {}", path.display()))?
        }
        None => RealismConfig::default(),
    };
    if let Some(n) = args.frames {
        config.frames_per_sequence = n;
    }
    if let Some(out) = &args.out {
        super::refuse_existing(out, args.force)?;
    }
    let real = realism::measure(&args.real, &config).context("measuring the real sequences")?;
    let kinds = args.same_weather.then(|| real.kinds.clone());
    let synth =
        realism::measure_kinds(&args.synth, &config, kinds.as_deref()).context("measuring the synthetic sequences")?;
    if let Some(k) = &kinds {
        println!("same weather: synthetic sequences of kind {} only", k.join(", "));
    }
    let by_kind = if args.by_kind {
        Some(
            realism::compare_by_kind(&real, &args.synth, &config)
                .context("measuring the synthetic sequences by kind")?,
        )
    } else {
        None
    };
    let report = realism::compare(real, synth, &config);
    print!("{}", realism::format_table(&report));
    if let Some(reports) = &by_kind {
        println!();
        print!("{}", realism::format_by_kind(reports));
    }
    if let Some(out) = &args.out {
        let mut json = serde_json::to_value(&report)?;
        if let Some(reports) = &by_kind {
            let map: serde_json::Map<String, serde_json::Value> = reports
                .iter()
                .map(|(k, r)| Ok((k.clone(), serde_json::to_value(r)?)))
                .collect::<Result<_, serde_json::Error>>()?;
            json["by_kind"] = serde_json::Value::Object(map);
        }
        super::write_output(out, serde_json::to_string_pretty(&json)?.as_bytes())?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
