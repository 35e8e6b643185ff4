//! Where an inference of the detector spends its time, stage by stage: the backbone, the RPN
//! (head convolutions, then decoding, top-k and rotated NMS of the proposals), and the RoI stage
//! (rotated pooling, box head, per-class NMS). A freshly initialised model of a training preset
//! (`paper`, `tiny`) on random 8-bit radar and BEV images of the preset's input size.
//!
//! `cargo run --release -p trainer --example profile_inference -- paper 3`
//! prints the median seconds of each stage over 3 runs (after one warm-up run).

use std::time::Instant;

use candle_core::{Device, Tensor};
use detector::{Detector, ModelConfig};
use trainer::TrainConfig;

/// The allocator the `radfuse` binary uses (crates/cli/src/main.rs), so that the stages cost here
/// what they cost there.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Seconds per stage and the proposal count.
pub type Profile = (Vec<(&'static str, f64)>, usize);

/// Median seconds per stage over `repeats` runs: `[("backbone", s), ("rpn", s), ("roi", s),
/// ("total", s)]`, plus the number of proposals of the last run.
pub fn run(cfg: &TrainConfig, repeats: usize) -> Result<Profile, Box<dyn std::error::Error>> {
    let (h, w) = (cfg.backbone.input.height, cfg.backbone.input.width);
    let cfg = ModelConfig { backbone: cfg.backbone.clone(), head: cfg.head.clone() };
    let det = Detector::new(&cfg, 0, &Device::Cpu)?;
    let radar = (Tensor::rand(0f32, 255.0, (1, 1, h, w), &Device::Cpu)?).to_dtype(candle_core::DType::U8)?;
    let bev = (Tensor::rand(0f32, 255.0, (1, 3, h, w), &Device::Cpu)?).to_dtype(candle_core::DType::U8)?;
    let bev = det.uses_bev().then_some(bev);
    let mut times: Vec<[f64; 3]> = Vec::new();
    let mut n_proposals = 0;
    for i in 0..repeats + 1 {
        let t = Instant::now();
        let features = det.backbone.forward_t(&radar, bev.as_ref(), false)?;
        let t_backbone = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let proposals = det.head.proposals(&features, (h, w))?;
        let t_rpn = t.elapsed().as_secs_f64();
        let t = Instant::now();
        det.head.roi_detect(&features, None, &proposals, (h, w))?;
        let t_roi = t.elapsed().as_secs_f64();
        n_proposals = proposals.iter().map(Vec::len).sum();
        if i > 0 {
            times.push([t_backbone, t_rpn, t_roi]);
        }
    }
    let median = |k: usize| {
        let mut v: Vec<f64> = times.iter().map(|t| t[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (b, r, o) = (median(0), median(1), median(2));
    Ok((vec![("backbone", b), ("rpn", r), ("roi", o), ("total", b + r + o)], n_proposals))
}

#[allow(dead_code)]
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let preset = args.get(1).map_or("paper", String::as_str);
    let repeats = args.get(2).map_or(Ok(3), |s| s.parse())?;
    let cfg = TrainConfig::preset(preset).ok_or_else(|| format!("no training preset named {preset:?}"))?;
    let (stages, proposals) = run(&cfg, repeats)?;
    println!("{preset}: {proposals} proposals; median of {repeats} runs");
    for (name, s) in stages {
        println!("{name:<10} {s:>8.3} s");
    }
    Ok(())
}
