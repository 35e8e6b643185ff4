//! `radfuse model`: the fusion-net backbone's blocks with parameters, output shapes and FLOPs for
//! a configuration (a preset or a TOML file), plus the detection head's parameter count (the
//! `detector` crate's model summary).

use std::path::PathBuf;

use anyhow::Context as _;
use detector::{ModelConfig, ModelSummary};
use fusion_net::FusionNetConfig;
use rpn_obb::HeadConfig;
use serde::Serialize;
use trainer::TrainConfig;

/// Print the backbone of Munir et al. block by block: trainable parameters, output shape for one
/// image at the configuration's input size, and FLOPs (2 x multiply-accumulates of the
/// convolutions). `backbone` = both branches, attention gates and the fusion 1x1 conv; `total`
/// adds the oriented detection head (rpn-obb) built for the backbone's output.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A preset (`paper` = Table I, `tiny` = the CPU configuration) or a fusion-net TOML file.
    #[arg(long, default_value = "paper")]
    pub config: String,
    /// TOML file with the detection head's settings (rpn-obb `HeadConfig`); otherwise the head
    /// of the training preset of the same name (`paper`, `tiny`), or rpn-obb's defaults.
    #[arg(long)]
    pub head: Option<PathBuf>,
    /// Print JSON: `{"config", "resolved": {the backbone config}, "blocks": [{"name", "params",
    /// "output_shape", "flops"}], "backbone_params", "head_params", "total_params",
    /// "backbone_flops"}`.
    #[arg(long)]
    pub json: bool,
    /// Also measure this machine's fp32 matmul rate (a 2048^3 Candle matmul, best of 5, on
    /// every thread Candle's gemm uses) and print the inference and training FLOP limits it
    /// implies; JSON gains `matmul_gflops`.
    #[arg(long)]
    pub measure_matmul: bool,
}

#[derive(Serialize)]
struct Report {
    config: String,
    /// The backbone config the numbers are for, every field resolved.
    resolved: FusionNetConfig,
    #[serde(flatten)]
    summary: ModelSummary,
    #[serde(skip_serializing_if = "Option::is_none")]
    matmul_gflops: Option<f64>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let backbone = FusionNetConfig::from_name_or_path(&args.config)?;
    let head = match &args.head {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            HeadConfig::from_toml(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => preset_head(&args.config),
    };
    let cfg = ModelConfig { backbone, head };
    let summary = ModelSummary::of(&cfg).context("building the detection head")?;
    let matmul_gflops = if args.measure_matmul {
        Some(
            detector::machine::matmul_gflops(&detector::parse_device("cpu")?, 2048, 5)
                .context("measuring the matmul rate")?,
        )
    } else {
        None
    };
    let report = Report { config: args.config.clone(), resolved: cfg.backbone.clone(), summary, matmul_gflops };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let (b, s) = (&cfg.backbone, &report.summary);
    println!(
        "fusion-net `{}`: fusion {:?}, input {}x{}x3, output stride {}",
        report.config,
        b.fusion,
        b.input.height,
        b.input.width,
        b.stride()
    );
    println!("{:<20} {:>12} {:>22} {:>12}", "block", "params", "output (1,C,H,W)", "GFLOPs");
    for blk in &s.blocks {
        let shape = format!("{:?}", blk.output_shape);
        println!("{:<20} {:>12} {:>22} {:>12.3}", blk.name, blk.params, shape, blk.flops as f64 / 1e9);
    }
    println!("{:<20} {:>12} {:>22} {:>12.3}", "backbone", s.backbone_params, "", s.backbone_flops as f64 / 1e9);
    println!("{:<20} {:>12}", "head (rpn-obb)", s.head_params);
    println!("{:<20} {:>12}", "total", s.total_params);
    let g = |f: u64| f as f64 / 1e9;
    let thin = if s.roi_map_flops > 0 { format!(", thin RoI map {:.3}", g(s.roi_map_flops)) } else { String::new() };
    println!(
        "GFLOPs: RPN {:.3}{thin}, box head {:.4} per RoI; inference {:.3}, training step {:.3} per image",
        g(s.rpn_flops),
        g(s.box_head_flops_per_roi),
        g(s.infer_flops),
        g(s.train_flops_per_image)
    );
    if let Some(rate) = report.matmul_gflops {
        println!(
            "matmul {rate:.1} GFLOP/s: FLOP limits {:.2} s per inference, {:.2} s per training image",
            g(s.infer_flops) / rate,
            g(s.train_flops_per_image) / rate
        );
    }
    Ok(())
}

/// The head a training preset named `name` trains (`tiny` has a narrower box head than the
/// paper's); rpn-obb's defaults for a TOML file.
fn preset_head(name: &str) -> HeadConfig {
    TrainConfig::preset(name).map(|c| c.head).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tiny_preset_counts_the_head_it_trains() {
        // 196,194 backbone + 658,119 head: the trainable tensors of a `tiny` checkpoint
        // (1,848,927 with session 4's three anchor sizes, docs/BENCHMARKS.md; session 25's
        // 22-px anchor adds 12 anchors x 6 outputs x 129 weights, 1,858,215; session 35's
        // 32-channel thin RoI map takes 96 x 49 x 256 weights out of fc1 and adds its own
        // 32 x 128 + 32; torch_train_step.py's mirror has the same count).
        let cfg = ModelConfig { backbone: FusionNetConfig::tiny(), head: preset_head("tiny") };
        assert_eq!(ModelSummary::of(&cfg).unwrap().head_params, 658_119);
        assert_eq!(preset_head("paper"), TrainConfig::paper().head);
        assert_eq!(preset_head("a/file.toml"), HeadConfig::default());
    }
}
