//! The training config: backbone, head, solver, augmentation, data and run settings as one
//! TOML document, with the built-in presets `paper` and `tiny`.
//!
//! A config file may start from a preset and override parts of it:
//! ```toml
//! preset = "tiny"
//! [run]
//! iterations = 2000
//! [backbone]
//! fusion = "radar_only"
//! ```
//! Without `preset`, missing fields take the `paper` values.

use std::path::Path;

use detector::ModelConfig;
use fusion_net::FusionNetConfig;
use rpn_obb::HeadConfig;
use serde::{Deserialize, Serialize};

use crate::augment::AugmentConfig;
use crate::error::{Result, TrainError};
use crate::optim::{OptimizerKind, SolverConfig};

/// Everything `radfuse train` needs besides paths. Saved as `RUN/config.toml`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The backbone (fusion-net; Table I).
    pub backbone: FusionNetConfig,
    /// The oriented two-stage head (rpn-obb).
    pub head: HeadConfig,
    /// SGD, LR schedule, clipping.
    pub solver: SolverConfig,
    /// Flips, scale, crop.
    pub augment: AugmentConfig,
    /// What to train and evaluate on.
    pub data: DataConfig,
    /// Length, checkpoints, evaluation, logging.
    pub run: RunConfig,
}

/// Data settings.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// Images per batch (the paper: 4).
    #[serde(default = "default_batch")]
    pub batch_size: usize,
    /// Training crop (width, height) in prepared pixels, multiples of the backbone stride;
    /// `None` trains on whole prepared images.
    #[serde(default)]
    pub crop: Option<(usize, usize)>,
    /// Training split: `good_weather` (RADIATE's train_good_weather folder, the paper's first
    /// setting), `good_and_bad_weather` (both train folders together: the default, RADIATE's own
    /// reading of its second setting), or any meta.json `set` name, e.g.
    /// `train_good_and_bad_weather` (that folder alone, which the paper's Table II counts: 9,760
    /// images). docs/TRAINING.md discusses the two readings.
    #[serde(default = "default_train_split")]
    pub train_split: String,
    /// Split evaluated periodically during training and by default in `radfuse eval`.
    #[serde(default = "default_eval_split")]
    pub eval_split: String,
    /// Train only on frames with at least one object (detectron2
    /// DATALOADER.FILTER_EMPTY_ANNOTATIONS = True; the RADIATE baseline drops empty frames).
    #[serde(default = "yes")]
    pub drop_empty_train: bool,
    /// Evaluate only on frames with ground truth (the RADIATE baseline's protocol). Off by
    /// default: frames without objects still count their false positives.
    #[serde(default)]
    pub drop_empty_eval: bool,
    /// Loader worker threads.
    #[serde(default = "default_workers")]
    pub workers: usize,
}

/// Run settings.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Training iterations (`--iterations` overrides).
    pub iterations: usize,
    /// Write a checkpoint every this many iterations (and at the end).
    #[serde(default = "default_checkpoint_period")]
    pub checkpoint_period: usize,
    /// Evaluate on `data.eval_split` every this many iterations (0 = only at the end).
    #[serde(default)]
    pub eval_period: usize,
    /// At most this many frames in periodic evaluations (0 = all).
    #[serde(default)]
    pub eval_max_frames: usize,
    /// Evaluate after the last iteration too (and point `RUN/best.json` by it). Off for a caller that
    /// runs `radfuse eval` on the whole split right after, as `cargo xtask demo` does.
    #[serde(default = "yes")]
    pub final_eval: bool,
    /// Write a metrics line every this many iterations.
    #[serde(default = "default_log_period")]
    pub log_period: usize,
    /// Stop after this many non-finite steps in a row.
    #[serde(default = "default_max_nonfinite")]
    pub max_consecutive_nonfinite: usize,
    /// Seed of every random choice (data order, augmentation, sampling, initialisation).
    #[serde(default)]
    pub seed: u64,
    /// Stochastic Weight Averaging (Izmailov et al., UAI 2018), not in the paper: from this
    /// iteration on, the equal-weight mean of the weights every `average_period` iterations,
    /// BatchNorm running statistics included (averaged like the weights, rather than
    /// recomputed as the SWA paper does). Checkpoints then also hold `average.safetensors`,
    /// which `radfuse eval` and `radfuse detect` use. `None` (the default) turns it off.
    #[serde(default)]
    pub average_from: Option<usize>,
    /// Iterations between the snapshots of `average_from`.
    #[serde(default = "default_average_period")]
    pub average_period: usize,
}

fn default_batch() -> usize {
    4
}
fn default_train_split() -> String {
    "good_and_bad_weather".into()
}
fn default_eval_split() -> String {
    "test".into()
}
fn yes() -> bool {
    true
}
fn default_workers() -> usize {
    2
}
fn default_checkpoint_period() -> usize {
    500
}
fn default_average_period() -> usize {
    10
}
fn default_log_period() -> usize {
    10
}
fn default_max_nonfinite() -> usize {
    5
}

impl TrainConfig {
    /// The paper's setting (§IV-B): the Table I backbone on whole 1152x1152 images, 100,000
    /// iterations at batch 4, SGD at LR 0.02, 12,000 proposals before NMS and 128 sampled RoIs,
    /// smooth L1 in the RPN loss (Eq. 5; beta 1/9, py-faster-rcnn's RPN). The paper's schedule
    /// sentence ("a linear scheduler" lowering the LR "by a factor of 0.1 after 1K iterations") is
    /// read as detectron2's WarmupMultiStepLR: a linear warm-up over the first 1,000 iterations
    /// and decays by 0.1. Where those decays fall the paper does not say: 60,000 and 80,000 are
    /// radfuse's choice (detectron2's 1x-schedule steps). docs/TRAINING.md discusses the literal
    /// reading (one decay at iteration 1,000).
    pub fn paper() -> Self {
        let mut head = HeadConfig::default();
        head.rpn.smooth_l1_beta = 1.0 / 9.0;
        // Two samples per bin side, not detectron2's adaptive `ceil(bin size)`: the paper's one
        // stride-16 level has no FPN to send large RoIs to coarser maps, so an adaptive grid on a
        // whole-image proposal samples up to 40x40 points per bin (a 58 s frame, most of it
        // here). 2 is torchvision's and mmrotate's RoIAlign(Rotated) setting (`sampling_ratio=2`,
        // `sample_num=2`); docs/FUSION_NET.md.
        head.roi.pooler.sampling_ratio = 2;
        Self {
            backbone: FusionNetConfig::paper(),
            head,
            solver: SolverConfig { steps: vec![60_000, 80_000], ..SolverConfig::default() },
            augment: AugmentConfig::default(),
            data: DataConfig {
                batch_size: default_batch(),
                crop: None,
                train_split: default_train_split(),
                eval_split: default_eval_split(),
                drop_empty_train: true,
                drop_empty_eval: false,
                workers: default_workers(),
            },
            run: RunConfig {
                iterations: 100_000,
                checkpoint_period: 5000,
                eval_period: 10_000,
                eval_max_frames: 0,
                final_eval: true,
                log_period: 20,
                max_consecutive_nonfinite: default_max_nonfinite(),
                seed: 0,
                average_from: None,
                average_period: default_average_period(),
            },
        }
    }

    /// A CPU-sized run: the `tiny` backbone on full-resolution prepared frames (0.174 m/px, the
    /// paper's grid), batches of two 384x384 training crops, AdamW, evaluation on whole frames,
    /// a narrower box head on a thin RoI feature map and fewer proposals, a short warm-up. Anchors 16, 22, 32, 64 px: the
    /// middle three of the RADIATE baseline's 8..128, which span RADIATE's vehicles (car ~15x33 px, bus ~27x74 px),
    /// plus 22 px, a car's own size (15.6 x 31 px at ratio 2): with 16 and 32 alone the best
    /// anchor of a car reaches rotated IoU 0.45 on average (docs/FUSION_ANALYSIS.md); on the
    /// cluttered demo world the 22-px anchor lifts AP50 from 0.081 to 0.142 (radar only) and
    /// 0.098 to 0.141 (mid fusion), docs/BENCHMARKS.md (session 25).
    /// Measured on the real sample (overfit check, docs/TRAINING.md): full resolution reaches
    /// AP50 0.61 in 400 iterations where 2x down-sampled frames reach 0.41 (adding anchors of
    /// 8 px cost AP50 on the demo data: 0.346 against 0.384).
    pub fn tiny() -> Self {
        let mut cfg = Self::paper();
        cfg.backbone = FusionNetConfig::tiny();
        // `tiny` was tuned with detectron2's adaptive sampling, on 384x384 crops whose RoIs
        // stay small.
        cfg.head.roi.pooler.sampling_ratio = 0;
        cfg.head.rpn.anchors.sizes = vec![16.0, 22.0, 32.0, 64.0];
        cfg.head.rpn.pre_nms_topk_train = 2000;
        cfg.head.rpn.post_nms_topk_train = 500;
        cfg.head.rpn.pre_nms_topk_test = 1000;
        cfg.head.rpn.post_nms_topk_test = 300;
        cfg.head.roi.fc_dim = 256;
        // The box head pools a 32-channel thin map of the 128-channel features (Light-Head
        // R-CNN's thin feature map; `head.roi.thin_channels`): fc1 was most of a step's FLOPs,
        // and the step is 37% (mid fusion) to 40% (radar only) shorter with it. On the demo's
        // data, 3400 iterations with it (less time than 2800 without) give AP50 0.088 / 0.074
        // (mid fusion, seeds 0 / 1) against 0.061 / 0.087, and radar only 0.061 / 0.064 against
        // 0.047 / 0.063: no measurable cost in AP50 (docs/BENCHMARKS.md, session 35).
        cfg.head.roi.thin_channels = 32;
        // Plain L1 in the RPN (detectron2's default), as `tiny` was tuned with; `paper` uses
        // smooth L1 (Eq. 5).
        cfg.head.rpn.smooth_l1_beta = 0.0;
        // Up to half of the 128 sampled RoIs positive (detectron2's default and `paper`: a
        // quarter): twice the box-regression signal per step, and localisation is what limits a
        // short run. Demo data, 1500 iterations: AP50 0.412 against 0.381 (docs/BENCHMARKS.md).
        cfg.head.roi.positive_fraction = 0.5;
        // AdamW at 1e-3 instead of the paper's SGD: on the demo data, 500 iterations reach AP50
        // 0.301 against SGD's 0.264 (docs/BENCHMARKS.md, session 3).
        cfg.solver = SolverConfig {
            optimizer: OptimizerKind::AdamW,
            base_lr: 1e-3,
            warmup_iters: 100,
            steps: vec![1200],
            ..SolverConfig::default()
        };
        // Short CPU schedules fit better without flips and scale jitter: the real-sample overfit
        // check reaches AP50 0.89 without them, 0.82 with left-right flips only and 0.66 with
        // the paper's flips and scale; on the synthetic demo they made no measurable difference
        // at 500 iterations (0.264 vs 0.275). Quarter turns are off here too (the real check
        // drops to 0.64 with them) but on in `cargo xtask demo` (xtask/demo.toml), whose test
        // split has crossing traffic. docs/TRAINING.md, docs/BENCHMARKS.md.
        cfg.augment = AugmentConfig {
            hflip_prob: 0.0,
            vflip_prob: 0.0,
            scale_range: (1.0, 1.0),
            rotate_range: (0.0, 0.0),
            quarter_turn_prob: 0.0,
            crop_contains_object: true,
        };
        // Batch 2 of 384x384 crops: 2.9x the iterations per second of batch 4 at 512x512, and a
        // better AP50 per second of training (demo data: 0.314 in 238 s against 0.312 in 285 s;
        // real overfit check: 0.938 in 96 s against 0.887 in 210 s).
        cfg.data.batch_size = 2;
        cfg.data.crop = Some((384, 384));
        cfg.run = RunConfig {
            iterations: 1500,
            checkpoint_period: 250,
            eval_period: 500,
            eval_max_frames: 60,
            final_eval: true,
            log_period: 10,
            max_consecutive_nonfinite: default_max_nonfinite(),
            seed: 0,
            average_from: None,
            average_period: default_average_period(),
        };
        cfg
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "tiny" => Some(Self::tiny()),
            _ => None,
        }
    }

    /// `paper`, `tiny`, or a TOML file (which may name a `preset` to start from).
    pub fn from_name_or_path(name_or_path: &str) -> Result<Self> {
        if let Some(cfg) = Self::preset(name_or_path) {
            return Ok(cfg);
        }
        let path = Path::new(name_or_path);
        if !path.is_file() {
            return Err(TrainError::Config(format!(
                "config {name_or_path:?} is neither a preset (paper, tiny) nor a file"
            )));
        }
        let in_file = |e: String| TrainError::Config(format!("{}: invalid training config: {e}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| in_file(e.to_string()))?;
        Self::from_toml_str(&text).map_err(|e| in_file(e.to_string()))
    }

    /// Parses a config document, starting from its `preset` (default `paper`) and overriding
    /// whatever it sets.
    pub fn from_toml_str(text: &str) -> Result<Self> {
        let bad = |e: &dyn std::fmt::Display| TrainError::Config(e.to_string());
        let mut user: toml::Table = toml::from_str(text).map_err(|e| bad(&e))?;
        let base_name = match user.remove("preset") {
            Some(toml::Value::String(s)) => s,
            Some(other) => return Err(bad(&format!("preset: expected a string (paper or tiny), found {other}"))),
            None => "paper".to_string(),
        };
        let Some(base) = Self::preset(&base_name) else {
            return Err(bad(&format!("preset: unknown preset {base_name:?} (expected paper or tiny)")));
        };
        let mut merged = toml::Table::try_from(&base).expect("a preset always serialises");
        merge(&mut merged, user);
        let cfg: Self = toml::Value::Table(merged).try_into().map_err(|e| bad(&e))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// This config with `overrides` applied, each `dotted.key=VALUE` (detectron2's `opts`
    /// style: `backbone.block1.kernel=11`, `solver.steps=[1000]`, `data.train_split=test`).
    /// VALUE is read as a TOML value, or as a string when it is not one. Unknown keys and
    /// wrong types are errors naming the override; the result is validated.
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Self> {
        let mut table = toml::Table::try_from(self).expect("a TrainConfig always serialises");
        for item in overrides {
            let bad = |why: &str| TrainError::Config(format!("override {item:?}: {why}"));
            let Some((key, raw)) = item.split_once('=') else {
                return Err(bad("expected KEY=VALUE, e.g. backbone.block1.kernel=11"));
            };
            let (key, raw) = (key.trim(), raw.trim());
            let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
                Ok(mut t) => t.remove("v").expect("the document has v"),
                Err(_) => toml::Value::String(raw.to_string()),
            };
            let parts: Vec<&str> = key.split('.').collect();
            if parts.iter().any(|p| p.is_empty()) {
                return Err(bad("the key has an empty part"));
            }
            let mut node = &mut table;
            for part in &parts[..parts.len() - 1] {
                let entry = node.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
                node = entry.as_table_mut().ok_or_else(|| bad(&format!("{part} is a value, not a section")))?;
            }
            node.insert(parts[parts.len() - 1].to_string(), value);
        }
        let cfg: Self = toml::Value::Table(table)
            .try_into()
            .map_err(|e| TrainError::Config(format!("overrides {overrides:?}: {e}")))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config as TOML (what `RUN/config.toml` holds).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("a TrainConfig always serialises")
    }

    /// Checks values that the parts do not check themselves.
    pub fn validate(&self) -> Result<()> {
        self.backbone.validate("backbone").map_err(|e| TrainError::Config(e.to_string()))?;
        self.augment.validate()?;
        self.solver.validate()?;
        let stride = self.backbone.stride();
        if self.data.batch_size == 0 || self.data.batch_size > 1024 {
            return Err(TrainError::Config(format!("data.batch_size = {}: expected 1..=1024", self.data.batch_size)));
        }
        if self.data.workers == 0 || self.data.workers > 64 {
            return Err(TrainError::Config(format!("data.workers = {}: expected 1..=64", self.data.workers)));
        }
        if self.data.train_split.is_empty() || self.data.eval_split.is_empty() {
            return Err(TrainError::Config("data.train_split and data.eval_split must name a split".into()));
        }
        if self.run.max_consecutive_nonfinite == 0 {
            return Err(TrainError::Config("run.max_consecutive_nonfinite must be at least 1".into()));
        }
        if let Some((w, h)) = self.data.crop {
            if w == 0 || h == 0 || w % stride != 0 || h % stride != 0 || w > 16_384 || h > 16_384 {
                return Err(TrainError::Config(format!(
                    "data.crop = ({w}, {h}): both sides must be positive multiples of the stride {stride}, at most 16384"
                )));
            }
        }
        if self.run.iterations == 0
            || self.run.checkpoint_period == 0
            || self.run.log_period == 0
            || self.run.average_period == 0
        {
            return Err(TrainError::Config(
                "run.iterations, run.checkpoint_period, run.log_period and run.average_period must be at least 1"
                    .into(),
            ));
        }
        self.head.validate().map_err(|e| TrainError::Config(format!("head: {e}")))?;
        Ok(())
    }

    /// The model this config trains (its `[backbone]` and `[head]`).
    pub fn model(&self) -> ModelConfig {
        ModelConfig { backbone: self.backbone.clone(), head: self.head.clone() }
    }
}

/// Recursively overrides `base` with `over` (tables merge, everything else replaces).
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_round_trip_through_toml() {
        for cfg in [TrainConfig::paper(), TrainConfig::tiny()] {
            let back = TrainConfig::from_toml_str(&cfg.to_toml_string()).unwrap();
            assert_eq!(back, cfg);
        }
    }

    #[test]
    fn dotted_overrides_set_nested_values_and_refuse_unknown_keys() {
        let tiny = TrainConfig::tiny();
        let sets = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let cfg = tiny
            .with_overrides(&sets(&["backbone.block1.kernel=11", "solver.steps=[5, 9]", "data.train_split=test"]))
            .unwrap();
        assert_eq!((cfg.backbone.block1.kernel, cfg.solver.steps.clone()), (11, vec![5, 9]));
        assert_eq!(cfg.data.train_split, "test");
        assert_eq!(cfg.backbone.block2.kernel, tiny.backbone.block2.kernel);
        for bad in ["backbone.block1.kernal=11", "backbone.block1.kernel=eleven", "run.iterations=0", "nokey", "a..b=1"]
        {
            assert!(tiny.with_overrides(&sets(&[bad])).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn a_file_overrides_its_preset() {
        let cfg =
            TrainConfig::from_toml_str("preset = \"tiny\"\n[run]\niterations = 7\n[data]\nbatch_size = 2\n").unwrap();
        let mut want = TrainConfig::tiny();
        want.run.iterations = 7;
        want.data.batch_size = 2;
        assert_eq!(cfg, want);
    }

    #[test]
    fn bad_values_are_named() {
        let err = TrainConfig::from_toml_str("preset = \"tiny\"\n[data]\ncrop = [100, 96]\n").unwrap_err();
        assert!(format!("{err:#}").contains("data.crop"), "{err:#}");
        let err = TrainConfig::from_toml_str("preset = \"huge\"\n").unwrap_err();
        assert!(format!("{err:#}").contains("huge"), "{err:#}");
        assert!(TrainConfig::from_toml_str("[run]\nbogus = 1\n").is_err());
    }

    #[test]
    fn the_demo_config_is_tiny_with_quarter_turns_and_weight_averaging() {
        // `cargo xtask demo` trains with this file; it must parse and differ from `tiny` only
        // where it says.
        let cfg = TrainConfig::from_toml_str(include_str!("../../../xtask/demo.toml")).unwrap();
        let mut want = TrainConfig::tiny();
        want.augment.quarter_turn_prob = 0.5;
        want.run.eval_period = 0;
        want.run.final_eval = false;
        want.run.iterations = 3000;
        want.solver.steps = vec![2550];
        want.run.average_from = Some(2550);
        want.run.average_period = 10;
        assert_eq!(cfg, want);
    }

    #[test]
    fn the_paper_preset_is_the_paper() {
        // §IV-B: 100K iterations, batch 4, SGD with LR 0.02, 12000 proposals, 128 RoIs; Eq. 5:
        // smooth L1 in the RPN; Table I: patch 16, kernels 11, dilations 2/4/8, no residuals.
        let cfg = TrainConfig::paper();
        assert_eq!(cfg.run.iterations, 100_000);
        assert_eq!(cfg.data.batch_size, 4);
        assert_eq!((cfg.solver.optimizer, cfg.solver.base_lr), (OptimizerKind::Sgd, 0.02));
        assert!(cfg.head.rpn.smooth_l1_beta > 0.0);
        assert_eq!(cfg.head.rpn.pre_nms_topk_train, 12_000);
        assert_eq!(cfg.head.roi.batch_size_per_image, 128);
        assert_eq!(cfg.head.rpn.loss_lambda, 10.0);
        let b = &cfg.backbone;
        assert!(!b.residual);
        assert_eq!((b.input_block.kernel, b.input_block.stride, b.input.height, b.input.width), (16, 16, 1152, 1152));
        assert_eq!((b.block1.kernel, b.block2.kernel, b.pfs.kernel), (11, 11, 11));
        assert_eq!(b.pfs.dilations, vec![2, 4, 8]);
        assert_eq!((b.block1.depth, b.block2.depth, b.pfs.depth), (3, 4, 5));
        assert_eq!(b.fusion, fusion_net::Fusion::Mid);
    }
}
