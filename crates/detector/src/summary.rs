//! The model summary behind `radfuse model`: the backbone's blocks (fusion-net's analytic
//! parameter and FLOP counts) and the oriented head's parameters, counted from the shapes it
//! requests when built, without allocating its weights.

use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Shape, Tensor};
use candle_nn::{Init, VarBuilder};
use fusion_net::{BlockSummary, block_summaries};
use rpn_obb::{HeadConfig, OrientedHead};
use serde::Serialize;

use crate::error::Result;
use crate::model::ModelConfig;

/// Parameters and FLOPs of a model config.
#[derive(Clone, Debug, Serialize)]
pub struct ModelSummary {
    /// Input size `[H, W]`.
    pub input_size: [usize; 2],
    /// The backbone's blocks in forward order.
    pub blocks: Vec<BlockSummary>,
    /// Trainable parameters of the backbone.
    pub backbone_params: usize,
    /// Trainable parameters of the head.
    pub head_params: usize,
    /// Both.
    pub total_params: usize,
    /// FLOPs of the backbone for one image.
    pub backbone_flops: u64,
    /// FLOPs of the RPN head on the backbone's map for one image (3x3 conv, objectness and
    /// delta 1x1 convs).
    pub rpn_flops: u64,
    /// FLOPs of the RoI stage's thin feature map for one image (its 1x1 convolution,
    /// `head.roi.thin_channels`; 0 when off).
    pub roi_map_flops: u64,
    /// FLOPs of the box head for one RoI (its FC layers, class and box outputs; the pooling's
    /// bilinear sampling is not counted).
    pub box_head_flops_per_roi: u64,
    /// One inference: backbone + RPN + the thin map + the box head on `post_nms_topk_test` RoIs.
    pub infer_flops: u64,
    /// One training step on one image: 3 x the forward of backbone + RPN + the thin map + the box head on
    /// `batch_size_per_image` sampled RoIs (backward ~ 2 x forward, the usual count for
    /// convolutions and matmuls, Kaplan et al. 2020 §2.1).
    pub train_flops_per_image: u64,
}

impl ModelSummary {
    /// Counts `cfg`.
    pub fn of(cfg: &ModelConfig) -> Result<Self> {
        let b = &cfg.backbone;
        let blocks = block_summaries(b);
        let backbone_params: usize = blocks.iter().map(|b| b.params).sum();
        let backbone_flops: u64 = blocks.iter().map(|b| b.flops).sum();
        let head_params = head_param_count(cfg.head.clone(), b.out_channels, b.stride())?;
        let (map_h, map_w) = (b.input.height / b.stride(), b.input.width / b.stride());
        let rpn_flops = rpn_flops(&cfg.head, b.out_channels, map_h * map_w);
        let thin = cfg.head.roi.thin_channels as u64;
        let roi_map_flops = 2 * (map_h * map_w) as u64 * b.out_channels as u64 * thin;
        let pooled_channels = if thin > 0 { cfg.head.roi.thin_channels } else { b.out_channels };
        let box_head_flops_per_roi = box_head_flops_per_roi(&cfg.head, pooled_channels);
        let image_flops = backbone_flops + rpn_flops + roi_map_flops;
        let infer_flops = image_flops + cfg.head.rpn.post_nms_topk_test as u64 * box_head_flops_per_roi;
        let train_forward = image_flops + cfg.head.roi.batch_size_per_image as u64 * box_head_flops_per_roi;
        Ok(Self {
            input_size: [b.input.height, b.input.width],
            blocks,
            backbone_params,
            head_params,
            total_params: backbone_params + head_params,
            backbone_flops,
            rpn_flops,
            roi_map_flops,
            box_head_flops_per_roi,
            infer_flops,
            train_flops_per_image: 3 * train_forward,
        })
    }
}

/// 2 x multiply-accumulates of the RPN head (rpn-obb `Rpn`): a 3x3 conv `C -> C`, then 1x1
/// convs to `A` objectness logits and `5 A` deltas, at `positions` map cells.
fn rpn_flops(head: &HeadConfig, channels: usize, positions: usize) -> u64 {
    let a = head.rpn.anchors.num_anchors() as u64;
    let (c, n) = (channels as u64, positions as u64);
    2 * n * (9 * c * c + c * a + c * 5 * a)
}

/// 2 x multiply-accumulates of the box head (rpn-obb `RoiHeads`) for one RoI: `num_fc` FC layers
/// of `fc_dim` on the pooled `C x P x P` features (`C` the thin map's channels when it is on;
/// plus the pooled image when enabled), then the class (`K + 1`) and box (`5 K`) outputs.
fn box_head_flops_per_roi(head: &HeadConfig, channels: usize) -> u64 {
    let roi = &head.roi;
    let image_dim = roi.image_pool().map_or(0, |ip| ip.channels * ip.pooled * ip.pooled);
    let mut dim = (channels * roi.pooler.pooled * roi.pooler.pooled + image_dim) as u64;
    let mut macs = 0u64;
    for _ in 0..roi.num_fc {
        macs += dim * roi.fc_dim as u64;
        dim = roi.fc_dim as u64;
    }
    let k = roi.num_classes as u64;
    macs += dim * (k + 1) + dim * 5 * k;
    2 * macs
}

/// Parameters of the rpn-obb head, counted from the shapes it requests when built (no weights
/// are allocated: each variable is a broadcast zero).
pub fn head_param_count(cfg: HeadConfig, in_channels: usize, stride: usize) -> Result<usize> {
    let recorder = ShapeRecorder::default();
    let shapes = recorder.shapes.clone();
    let vb = VarBuilder::from_backend(Box::new(recorder), DType::F32, Device::Cpu);
    OrientedHead::new(cfg, in_channels, stride, vb)?;
    let shapes = shapes.lock().expect("recorder lock poisoned");
    Ok(shapes.iter().map(|(_, shape)| shape.elem_count()).sum())
}

/// A VarBuilder backend that records every requested variable's name and shape.
#[derive(Default)]
struct ShapeRecorder {
    shapes: Arc<Mutex<Vec<(String, Shape)>>>,
}

impl candle_nn::var_builder::SimpleBackend for ShapeRecorder {
    fn get(&self, s: Shape, name: &str, _h: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let mut shapes = self.shapes.lock().expect("recorder lock poisoned");
        if !shapes.iter().any(|(n, _)| n == name) {
            shapes.push((name.to_owned(), s.clone()));
        }
        Tensor::zeros((), dtype, dev)?.broadcast_as(s)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("shape recorder: {name} requested without a shape")
    }

    fn contains_tensor(&self, _name: &str) -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    use candle_nn::VarMap;
    use fusion_net::FusionNetConfig;

    use super::*;

    /// The shape recorder counts exactly what a real VarMap holds after building the head.
    #[test]
    fn the_tiny_preset_counts_the_head_it_trains() {
        // 196,194 backbone + 1,858,215 head: the trainable tensors of a `tiny` checkpoint
        // before session 35's thin RoI map (docs/BENCHMARKS.md).
        // The tiny training preset's head then: anchors 16/22/32/64 and a 256-wide box head.
        let cfg = FusionNetConfig::tiny();
        let mut head_cfg = HeadConfig::default();
        head_cfg.rpn.anchors.sizes = vec![16.0, 22.0, 32.0, 64.0];
        head_cfg.roi.fc_dim = 256;
        let head = head_param_count(head_cfg, cfg.out_channels, cfg.stride()).unwrap();
        assert_eq!(head, 1_858_215);
    }

    /// The paper's head: the counts the issue that asked for them gives by hand (RPN 3x3 conv
    /// ~98 GFLOP, box head on 1,000 test RoIs ~105 GFLOP), here exact.
    #[test]
    fn paper_head_flops() {
        let head = HeadConfig::default();
        // 72 x 72 cells, 1024 channels, 60 anchors: 2 * 5184 * (9 * 1024^2 + 1024 * 360).
        assert_eq!(rpn_flops(&head, 1024, 72 * 72), 2 * 5184 * (9 * 1024 * 1024 + 1024 * 360));
        // 50,176 -> 1024 -> 1024 -> (2 + 5).
        assert_eq!(box_head_flops_per_roi(&head, 1024), 2 * (50_176 * 1024 + 1024 * 1024 + 1024 * 7));
        let cfg = ModelConfig { backbone: FusionNetConfig::paper(), head };
        let s = ModelSummary::of(&cfg).unwrap();
        assert_eq!(s.infer_flops, s.backbone_flops + s.rpn_flops + 1000 * s.box_head_flops_per_roi);
        assert_eq!(s.train_flops_per_image, 3 * (s.backbone_flops + s.rpn_flops + 128 * s.box_head_flops_per_roi));
        assert!((390e9..420e9).contains(&(s.infer_flops as f64)), "{}", s.infer_flops);
    }

    /// The thin map's 1x1 convolution is counted once per image and the box head on its
    /// channels: `tiny` at 576 x 576 (36 x 36 cells of 128 channels) with a 32-channel map.
    #[test]
    fn the_thin_map_is_counted_per_image_and_narrows_the_box_head() {
        let mut head = HeadConfig::default();
        head.roi.fc_dim = 256;
        head.roi.thin_channels = 32;
        let cfg = ModelConfig { backbone: FusionNetConfig::tiny(), head: head.clone() };
        let s = ModelSummary::of(&cfg).unwrap();
        assert_eq!(s.roi_map_flops, 2 * 36 * 36 * 128 * 32);
        // 32 x 7 x 7 = 1568 -> 256 -> 256 -> (2 + 5).
        assert_eq!(s.box_head_flops_per_roi, 2 * (1568 * 256 + 256 * 256 + 256 * 7));
        let image = s.backbone_flops + s.rpn_flops + s.roi_map_flops;
        assert_eq!(s.infer_flops, image + 1000 * s.box_head_flops_per_roi);
        assert_eq!(s.train_flops_per_image, 3 * (image + 128 * s.box_head_flops_per_roi));
        // The map's weights (32 x 128 + 32) are the head's only new parameters; fc1 shrinks by
        // (128 - 32) x 49 x 256.
        head.roi.thin_channels = 0;
        let wide = head_param_count(head.clone(), 128, 16).unwrap();
        head.roi.thin_channels = 32;
        let thin = head_param_count(head, 128, 16).unwrap();
        assert_eq!(wide - thin, 96 * 49 * 256 - (32 * 128 + 32));
    }

    #[test]
    fn head_count_matches_a_built_head() {
        let cfg = FusionNetConfig::tiny();
        let counted = head_param_count(HeadConfig::default(), cfg.out_channels, cfg.stride()).unwrap();
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        OrientedHead::new(HeadConfig::default(), cfg.out_channels, cfg.stride(), vb).unwrap();
        let built: usize = varmap.all_vars().iter().map(|v| v.as_tensor().elem_count()).sum();
        assert_eq!(counted, built);
        assert!(counted > 0);
    }
}
