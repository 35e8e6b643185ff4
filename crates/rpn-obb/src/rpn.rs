//! The rotated region proposal network (detectron2 `RRPN` with `StandardRPNHead`): head, anchor
//! labelling, loss, and proposals.
//!
//! Flow for a `(B, C, H, W)` feature map of stride `s`: a 3x3 conv + ReLU, then 1x1 objectness
//! (`A` channels) and 1x1 deltas (`5A`) per location, flattened to `(B, H*W*A)` and
//! `(B, H*W*A, 5)` in [`AnchorGrid`] order. Training labels anchors by rotated IoU
//! (`< 0.3` background, `>= 0.7` foreground, plus each ground truth's best anchors), samples 256
//! per image with at most half foreground, and applies the paper's loss
//! `L = (1/N_cls) sum L_cls + lambda (1/N_reg) sum p* L_reg`. Proposals: top-k anchors by
//! objectness (on the host), decoded, clipped, rotated NMS, top-k again; always detached.

use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, Init, VarBuilder};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::anchors::{AnchorConfig, AnchorGrid};
use crate::coder::{BoxCoder, RPN_WEIGHTS};
use crate::error::{Result, RpnError};
use crate::loss::{bce_with_logits, smooth_l1};
use crate::matcher::{LABEL_BG, LABEL_FG, Matcher, iou_pairs_anchors, sample_balanced};
use crate::nms::nms_rotated_top;
use crate::targets::ImageTargets;
use coco_eval::boxes::clip_to_image;
use coco_eval::obb::Obb;

/// How the regression term of the RPN loss is normalised.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegNormalizer {
    /// `N_reg` = number of anchor locations, `B * H * W` (Ren et al., Faster R-CNN Eq. 1, where
    /// `lambda = 10` with `N_cls = 256` and `N_reg ~ 2400` balances the two terms).
    AnchorLocations,
    /// `N_reg` = number of sampled anchors, as `N_cls` (detectron2's normalisation, which it
    /// pairs with `lambda = 1`).
    SampledAnchors,
}

/// RPN settings; every default cites its source.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RpnConfig {
    /// Anchor shapes (RADIATE baseline sizes, ratios and angles).
    #[serde(default)]
    pub anchors: AnchorConfig,
    /// `[bg_below, fg_from]`: detectron2 `MODEL.RPN.IOU_THRESHOLDS = [0.3, 0.7]` (the paper's
    /// Faster R-CNN rule).
    #[serde(default = "default_rpn_iou")]
    pub iou_thresholds: [f32; 2],
    /// Anchors sampled per image for the loss: `MODEL.RPN.BATCH_SIZE_PER_IMAGE = 256`.
    #[serde(default = "default_rpn_batch")]
    pub batch_size_per_image: usize,
    /// Largest foreground share of the sample: `MODEL.RPN.POSITIVE_FRACTION = 0.5`.
    #[serde(default = "default_half")]
    pub positive_fraction: f32,
    /// Box-coding weights: RADIATE baseline `MODEL.RPN.BBOX_REG_WEIGHTS = (1, 1, 1, 1, 1)`.
    #[serde(default = "default_rpn_weights")]
    pub bbox_reg_weights: [f32; 5],
    /// Smooth-L1 beta of the box regression loss. The paper's Eq. 5 uses smooth L1 (§III-D), which
    /// the `paper` training preset sets to 1/9 (py-faster-rcnn's RPN, `sigma = 3`); this default is
    /// detectron2's `MODEL.RPN.SMOOTH_L1_BETA = 0.0` (plain L1), kept by the RADIATE baseline.
    #[serde(default)]
    pub smooth_l1_beta: f32,
    /// `lambda` of the paper's RPN loss (Eq. 5, §III-D: lambda = 10, as in Faster R-CNN).
    #[serde(default = "default_lambda")]
    pub loss_lambda: f32,
    /// `N_reg` of the paper's RPN loss (Eq. 5); `N_cls` is always the number of sampled anchors.
    #[serde(default = "default_reg_normalizer")]
    pub reg_normalizer: RegNormalizer,
    /// Proposals kept before NMS in training (the paper: 12000; detectron2
    /// `MODEL.RPN.PRE_NMS_TOPK_TRAIN = 12000`).
    #[serde(default = "default_pre_train")]
    pub pre_nms_topk_train: usize,
    /// Proposals kept before NMS at test time (detectron2 `PRE_NMS_TOPK_TEST = 6000`).
    #[serde(default = "default_pre_test")]
    pub pre_nms_topk_test: usize,
    /// Proposals kept after NMS in training (detectron2 `POST_NMS_TOPK_TRAIN = 2000`).
    #[serde(default = "default_post_train")]
    pub post_nms_topk_train: usize,
    /// Proposals kept after NMS at test time (detectron2 `POST_NMS_TOPK_TEST = 1000`).
    #[serde(default = "default_post_test")]
    pub post_nms_topk_test: usize,
    /// Rotated NMS threshold on proposals (detectron2 `MODEL.RPN.NMS_THRESH = 0.7`).
    #[serde(default = "default_rpn_nms")]
    pub nms_thresh: f32,
    /// Proposals with a side not above this (pixels) are dropped (detectron2
    /// `MODEL.PROPOSAL_GENERATOR.MIN_SIZE = 0`).
    #[serde(default)]
    pub min_box_size: f32,
    /// Encode each ground truth in its representation closest in angle to its anchor
    /// ([`crate::coder::fold_angle_towards`]; radfuse's choice, detectron2 does not fold).
    #[serde(default = "default_fold")]
    pub fold_target_angles: bool,
}

/// Folding target angles is on by default.
pub(crate) fn default_fold() -> bool {
    true
}

fn default_rpn_iou() -> [f32; 2] {
    [0.3, 0.7]
}
fn default_rpn_batch() -> usize {
    256
}
fn default_half() -> f32 {
    0.5
}
fn default_rpn_weights() -> [f32; 5] {
    RPN_WEIGHTS
}
fn default_lambda() -> f32 {
    10.0
}
fn default_reg_normalizer() -> RegNormalizer {
    RegNormalizer::AnchorLocations
}
fn default_pre_train() -> usize {
    12000
}
fn default_pre_test() -> usize {
    6000
}
fn default_post_train() -> usize {
    2000
}
fn default_post_test() -> usize {
    1000
}
fn default_rpn_nms() -> f32 {
    0.7
}

impl Default for RpnConfig {
    fn default() -> Self {
        Self {
            anchors: AnchorConfig::default(),
            iou_thresholds: default_rpn_iou(),
            batch_size_per_image: default_rpn_batch(),
            positive_fraction: default_half(),
            bbox_reg_weights: default_rpn_weights(),
            smooth_l1_beta: 0.0,
            loss_lambda: default_lambda(),
            reg_normalizer: default_reg_normalizer(),
            pre_nms_topk_train: default_pre_train(),
            pre_nms_topk_test: default_pre_test(),
            post_nms_topk_train: default_post_train(),
            post_nms_topk_test: default_post_test(),
            nms_thresh: default_rpn_nms(),
            min_box_size: 0.0,
            fold_target_angles: default_fold(),
        }
    }
}

impl RpnConfig {
    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> std::result::Result<(), String> {
        self.anchors.validate()?;
        let [lo, hi] = self.iou_thresholds;
        if !(0.0..=1.0).contains(&lo) || !(lo..=1.0).contains(&hi) {
            return Err(format!("rpn.iou_thresholds {:?}: expected 0 <= low <= high <= 1", self.iou_thresholds));
        }
        if self.batch_size_per_image == 0 || !(0.0..=1.0).contains(&self.positive_fraction) {
            return Err("rpn.batch_size_per_image must be > 0 and rpn.positive_fraction in [0, 1]".into());
        }
        if self.bbox_reg_weights.iter().any(|w| !(w.is_finite() && *w > 0.0)) {
            return Err(format!("rpn.bbox_reg_weights {:?} must be positive", self.bbox_reg_weights));
        }
        if self.smooth_l1_beta < 0.0 || self.loss_lambda < 0.0 || !(0.0..=1.0).contains(&self.nms_thresh) {
            return Err("rpn.smooth_l1_beta and rpn.loss_lambda must be >= 0, rpn.nms_thresh in [0, 1]".into());
        }
        Ok(())
    }
}

/// A proposal: a detached box and its objectness logit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Proposal {
    /// The decoded box, image pixels.
    pub obb: Obb,
    /// Objectness logit (before sigmoid).
    pub logit: f32,
}

/// detectron2 `StandardRPNHead`: 3x3 conv (C -> C) + ReLU, then 1x1 objectness (A) and 1x1
/// deltas (5A). Weights `conv`, `objectness_logits`, `anchor_deltas` (detectron2's names),
/// initialised N(0, 0.01) with zero biases as detectron2 does.
#[derive(Debug)]
pub struct RpnHead {
    conv: Conv2d,
    objectness_w: Tensor,
    objectness_b: Tensor,
    deltas_w: Tensor,
    deltas_b: Tensor,
    num_anchors: usize,
}

impl RpnHead {
    /// A head for `in_channels` features and `num_anchors` anchors per location.
    pub fn new(in_channels: usize, num_anchors: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let init = Init::Randn { mean: 0.0, stdev: 0.01 };
        let cvb = vb.pp("conv");
        let w = cvb.get_with_hints((in_channels, in_channels, 3, 3), "weight", init)?;
        let b = cvb.get_with_hints(in_channels, "bias", Init::Const(0.0))?;
        let conv = Conv2d::new(w, Some(b), Conv2dConfig { padding: 1, ..Default::default() });
        let ovb = vb.pp("objectness_logits");
        let objectness_w = ovb.get_with_hints((num_anchors, in_channels, 1, 1), "weight", init)?;
        let objectness_b = ovb.get_with_hints(num_anchors, "bias", Init::Const(0.0))?;
        let dvb = vb.pp("anchor_deltas");
        let deltas_w = dvb.get_with_hints((5 * num_anchors, in_channels, 1, 1), "weight", init)?;
        let deltas_b = dvb.get_with_hints(5 * num_anchors, "bias", Init::Const(0.0))?;
        Ok(Self { conv, objectness_w, objectness_b, deltas_w, deltas_b, num_anchors })
    }

    /// `features`: `(B, C, H, W)`. Returns objectness logits `(B, H*W*A)` and deltas
    /// `(B, H*W*A, 5)`, anchor index `(y * W + x) * A + k`. The 3x3 convolution runs as
    /// im2col plus matmul and the 1x1 convolutions as matmuls over `(B*H*W, C)`: same result as
    /// conv2d, and a much faster backward on the CPU (candle's conv2d backward is a scalar
    /// conv_transpose2d there: docs/ARCHITECTURE.md, Candle notes).
    pub fn forward(&self, features: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        let (b, c, h, w) = features.dims4()?;
        let expected = self.conv.weight().dim(1)?;
        assert_eq!(c, expected, "RpnHead: features have {c} channels, the head was built for {expected}");
        let a = self.num_anchors;
        let rows = tensor_ops::relu(&conv3x3_rows(features, self.conv.weight(), self.conv.bias())?)?;
        let c_out = rows.dim(1)?;
        let ow = self.objectness_w.reshape((a, c_out))?;
        let logits = tensor_ops::add_bias(&rows.matmul(&ow.t()?)?, &self.objectness_b, 1)?.reshape((b, h * w * a))?;
        let dw = self.deltas_w.reshape((5 * a, c_out))?;
        let deltas = tensor_ops::add_bias(&rows.matmul(&dw.t()?)?, &self.deltas_b, 1)?.reshape((b, h * w * a, 5))?;
        Ok((logits, deltas))
    }
}

/// The RPN's raw outputs for a batch, with the anchors they refer to.
#[derive(Debug)]
pub struct RpnOutput {
    /// `(B, H*W*A)` objectness logits.
    pub logits: Tensor,
    /// `(B, H*W*A, 5)` deltas.
    pub deltas: Tensor,
    /// The `H*W*A` anchors.
    pub anchors: Arc<AnchorGrid>,
}

/// Counts from one RPN loss evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RpnStats {
    /// Foreground anchors sampled, whole batch.
    pub fg: usize,
    /// Background anchors sampled, whole batch.
    pub bg: usize,
}

/// The rotated RPN: head, anchors and the training and proposal logic.
#[derive(Debug)]
pub struct Rpn {
    cfg: RpnConfig,
    head: RpnHead,
    stride: usize,
    grid_cache: Mutex<Option<Arc<AnchorGrid>>>,
}

impl Rpn {
    /// An RPN over features of `in_channels` channels at `stride` image pixels per cell.
    pub fn new(cfg: RpnConfig, in_channels: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        cfg.validate().map_err(RpnError::Config)?;
        if stride == 0 {
            return Err(RpnError::Config("stride must be positive".into()));
        }
        let head = RpnHead::new(in_channels, cfg.anchors.num_anchors(), vb)?;
        Ok(Self { cfg, head, stride, grid_cache: Mutex::new(None) })
    }

    /// The configuration.
    pub fn config(&self) -> &RpnConfig {
        &self.cfg
    }

    /// The anchors of an `(h, w)` map (cached for the last size seen).
    pub fn anchors(&self, h: usize, w: usize) -> Arc<AnchorGrid> {
        let mut cache = self.grid_cache.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(g) = cache.as_ref()
            && g.height == h
            && g.width == w
        {
            return g.clone();
        }
        let grid = Arc::new(AnchorGrid::new(&self.cfg.anchors, h, w, self.stride as f32));
        *cache = Some(grid.clone());
        grid
    }

    /// `features`: `(B, C, H, W)`. Runs the head.
    pub fn forward(&self, features: &Tensor) -> Result<RpnOutput> {
        let (_b, _c, h, w) = features.dims4()?;
        let (logits, deltas) = self.head.forward(features)?;
        Ok(RpnOutput { logits, deltas, anchors: self.anchors(h, w) })
    }

    /// The RPN loss terms `(cls, reg)` (scalars; `reg` already multiplied by lambda) for
    /// `targets` (one per image; validated by the caller).
    pub fn losses(
        &self,
        out: &RpnOutput,
        targets: &[ImageTargets],
        rng: &mut impl Rng,
    ) -> Result<(Tensor, Tensor, RpnStats)> {
        let (b, n) = out.logits.dims2()?;
        assert_eq!(targets.len(), b, "Rpn::losses: {} targets for a batch of {b}", targets.len());
        let grid = &out.anchors;
        let coder = BoxCoder::new(self.cfg.bbox_reg_weights);
        let matcher = Matcher {
            bg_below: self.cfg.iou_thresholds[0],
            fg_from: self.cfg.iou_thresholds[1],
            allow_low_quality: true,
        };
        let mut cls_idx: Vec<u32> = Vec::new();
        let mut cls_target: Vec<f32> = Vec::new();
        let mut reg_idx: Vec<u32> = Vec::new();
        let mut reg_target: Vec<f32> = Vec::new();
        let mut stats = RpnStats::default();
        for (img, t) in targets.iter().enumerate() {
            let pairs = iou_pairs_anchors(&t.boxes, grid);
            let m = matcher.run(t.boxes.len(), n, &pairs);
            let (fg, bg) = sample_balanced(
                &m.labels,
                |l| l == LABEL_FG,
                |l| l == LABEL_BG,
                self.cfg.batch_size_per_image,
                self.cfg.positive_fraction,
                rng,
            );
            stats.fg += fg.len();
            stats.bg += bg.len();
            for &i in &fg {
                let global = (img * n + i) as u32;
                cls_idx.push(global);
                cls_target.push(1.0);
                reg_idx.push(global);
                let anchor = &grid.anchors[i];
                let gt = &t.boxes[m.gt_index[i]];
                let gt = if self.cfg.fold_target_angles { crate::coder::fold_angle_towards(anchor, gt) } else { *gt };
                reg_target.extend(coder.encode(anchor, &gt));
            }
            for &i in &bg {
                cls_idx.push((img * n + i) as u32);
                cls_target.push(0.0);
            }
        }
        let dev = out.logits.device();
        let n_cls = cls_idx.len().max(1) as f64;
        let n_reg = match self.cfg.reg_normalizer {
            RegNormalizer::AnchorLocations => (b * grid.height * grid.width).max(1) as f64,
            RegNormalizer::SampledAnchors => n_cls,
        };
        let cls = if cls_idx.is_empty() {
            (out.logits.sum_all()? * 0.0)?
        } else {
            let k = cls_idx.len();
            let picked = out.logits.flatten_all()?.index_select(&Tensor::from_vec(cls_idx, k, dev)?, 0)?;
            (bce_with_logits(&picked, &Tensor::from_vec(cls_target, k, dev)?)?.sum_all()? / n_cls)?
        };
        let reg = if reg_idx.is_empty() {
            (out.deltas.sum_all()? * 0.0)?
        } else {
            let k = reg_idx.len();
            let picked = out.deltas.reshape((b * n, 5))?.index_select(&Tensor::from_vec(reg_idx, k, dev)?, 0)?;
            let diff = (picked - Tensor::from_vec(reg_target, (k, 5), dev)?)?;
            (smooth_l1(&diff, self.cfg.smooth_l1_beta)?.sum_all()? * (f64::from(self.cfg.loss_lambda) / n_reg))?
        };
        Ok((cls, reg, stats))
    }

    /// Proposals per image, best first (detectron2 `find_top_rrpn_proposals`): the
    /// `pre_nms_topk` anchors of highest objectness (selected on the host), decoded, clipped
    /// when nearly horizontal, boxes with a non-finite value or a side `<= min_box_size` dropped,
    /// rotated NMS at `nms_thresh`, the first `post_nms_topk` kept. `image_size` is
    /// `(height, width)` in pixels. Detached: plain host values.
    pub fn proposals(&self, out: &RpnOutput, image_size: (usize, usize), training: bool) -> Result<Vec<Vec<Proposal>>> {
        let (b, n) = out.logits.dims2()?;
        let logits: Vec<f32> =
            out.logits.detach().to_dtype(DType::F32)?.to_device(&Device::Cpu)?.flatten_all()?.to_vec1()?;
        let deltas: Vec<f32> =
            out.deltas.detach().to_dtype(DType::F32)?.to_device(&Device::Cpu)?.flatten_all()?.to_vec1()?;
        let (pre, post) = if training {
            (self.cfg.pre_nms_topk_train, self.cfg.post_nms_topk_train)
        } else {
            (self.cfg.pre_nms_topk_test, self.cfg.post_nms_topk_test)
        };
        let coder = BoxCoder::new(self.cfg.bbox_reg_weights);
        let grid = &out.anchors;
        let mut all = Vec::with_capacity(b);
        for img in 0..b {
            let scores = &logits[img * n..(img + 1) * n];
            let top = top_k_desc(scores, pre);
            let mut boxes = Vec::with_capacity(top.len());
            let mut box_scores = Vec::with_capacity(top.len());
            for &i in &top {
                let d = &deltas[(img * n + i) * 5..][..5];
                let decoded = coder.decode(&grid.anchors[i], [d[0], d[1], d[2], d[3], d[4]]);
                let clipped = clip_to_image(&decoded, image_size, 1.0);
                let finite = clipped.to_array().iter().all(|v| v.is_finite()) && scores[i].is_finite();
                if finite && clipped.w > self.cfg.min_box_size && clipped.h > self.cfg.min_box_size {
                    boxes.push(clipped);
                    box_scores.push(scores[i]);
                }
            }
            let keep = nms_rotated_top(&boxes, &box_scores, self.cfg.nms_thresh, post);
            all.push(keep.into_iter().map(|k| Proposal { obb: boxes[k], logit: box_scores[k] }).collect());
        }
        Ok(all)
    }
}

/// A 3x3, stride-1, padding-1 convolution as im2col + matmul. `x`: `(B, C, H, W)`, `weight`:
/// `(C_out, C, 3, 3)`, `bias`: `(C_out)`. Returns `(B*H*W, C_out)`, row `(b, y, x)` row-major.
/// Each image is one `(C_out, 9C) x (9C, H*W)` product with no permuted copy of the columns
/// (9x the input: 191 MB for the paper's 1024 x 72 x 72; the copy was a third of the
/// convolution's time), on the CPU in [`crate::conv3x3`]'s custom op, which keeps no columns for
/// backward. Only the `(C_out, H*W)` output is transposed into rows.
pub fn conv3x3_rows(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> candle_core::Result<Tensor> {
    let (b, _c, h, w) = x.dims4()?;
    let c_out = weight.dim(0)?;
    let out = crate::conv3x3::conv3x3(x, weight)?.transpose(1, 2)?.reshape((b * h * w, c_out))?;
    match bias {
        Some(bias) => tensor_ops::add_bias(&out, bias, 1),
        None => Ok(out),
    }
}

/// [`conv3x3_rows`] as it was before: the im2col columns permuted to `(B*H*W, 9C)` rows (a
/// strided copy of 9x the input) and multiplied by the transposed weight. Kept as the reference
/// of the test and the side-by-side bench (`benches/rpn_obb.rs`, docs/BENCHMARKS.md). Same
/// shapes and result.
#[doc(hidden)]
pub fn conv3x3_rows_permuted(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> candle_core::Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    let c_out = weight.dim(0)?;
    let cols = crate::conv3x3::im2col3x3(x)?.permute((0, 3, 4, 1, 2))?.reshape((b * h * w, c * 9))?;
    let out = cols.matmul(&weight.reshape((c_out, c * 9))?.t()?)?;
    match bias {
        Some(bias) => out.broadcast_add(bias),
        None => Ok(out),
    }
}

/// Indices of the `k` largest scores, descending, ties by index (NaN last).
pub(crate) fn top_k_desc(scores: &[f32], k: usize) -> Vec<usize> {
    let key = |i: usize| {
        if scores[i].is_nan() { f32::NEG_INFINITY } else { scores[i] }
    };
    let cmp = |a: &usize, b: &usize| key(*b).total_cmp(&key(*a)).then(a.cmp(b));
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    let k = k.min(idx.len());
    if k == 0 {
        return Vec::new();
    }
    if k < idx.len() {
        idx.select_nth_unstable_by(k - 1, cmp);
        idx.truncate(k);
    }
    idx.sort_by(cmp);
    idx
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Module;
    use candle_nn::VarMap;

    #[test]
    fn top_k_is_sorted_and_stable() {
        let s = [0.1, 0.9, f32::NAN, 0.5, 0.9, -1.0];
        assert_eq!(top_k_desc(&s, 3), vec![1, 4, 3]);
        assert_eq!(top_k_desc(&s, 10), vec![1, 4, 3, 0, 5, 2]);
        assert!(top_k_desc(&s, 0).is_empty());
    }

    #[test]
    fn im2col_conv_equals_conv2d_forward_and_backward() {
        let dev = Device::Cpu;
        let x = candle_core::Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, 3, 5, 6), &dev).unwrap()).unwrap();
        let wt = candle_core::Var::from_tensor(&Tensor::randn(0f32, 1.0, (4, 3, 3, 3), &dev).unwrap()).unwrap();
        let bias = Tensor::randn(0f32, 1.0, 4, &dev).unwrap();
        let conv =
            Conv2d::new(wt.as_tensor().clone(), Some(bias.clone()), Conv2dConfig { padding: 1, ..Default::default() });
        let reference =
            conv.forward(x.as_tensor()).unwrap().permute((0, 2, 3, 1)).unwrap().reshape((2 * 5 * 6, 4)).unwrap();
        let ours = conv3x3_rows(x.as_tensor(), wt.as_tensor(), Some(&bias)).unwrap();
        let diff = (&reference - &ours).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(diff < 1e-4, "forward differs by {diff}");
        let permuted = conv3x3_rows_permuted(x.as_tensor(), wt.as_tensor(), Some(&bias)).unwrap();
        let diff = (&permuted - &ours).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(diff < 1e-5, "the per-image matmul differs from the permuted columns by {diff}");
        let up = Tensor::randn(0f32, 1.0, (60, 4), &dev).unwrap();
        let g_ref = (reference * &up).unwrap().sum_all().unwrap().backward().unwrap();
        let g_ours = (ours * &up).unwrap().sum_all().unwrap().backward().unwrap();
        for v in [&x, &wt] {
            let a = g_ref.get(v.as_tensor()).unwrap();
            let b = g_ours.get(v.as_tensor()).unwrap();
            let diff = (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(diff < 1e-3, "gradient differs by {diff}");
        }
    }

    #[test]
    fn head_shapes_and_anchor_order() {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let head = RpnHead::new(4, 6, vb).unwrap();
        let x = Tensor::randn(0f32, 1.0, (2, 4, 3, 5), &Device::Cpu).unwrap();
        let (logits, deltas) = head.forward(&x).unwrap();
        assert_eq!(logits.dims(), &[2, 3 * 5 * 6]);
        assert_eq!(deltas.dims(), &[2, 3 * 5 * 6, 5]);
        // The matmul form equals detectron2's conv + view/permute: check one anchor by hand.
        let t = head.conv.forward(&x).unwrap().relu().unwrap();
        let ow = head.objectness_w.reshape((6, 4)).unwrap();
        let (img, y, xx, k) = (1usize, 2usize, 3usize, 4usize);
        let feat: Vec<f32> =
            t.get(img).unwrap().flatten_from(1).unwrap().t().unwrap().get(y * 5 + xx).unwrap().to_vec1().unwrap();
        let wrow: Vec<f32> = ow.get(k).unwrap().to_vec1().unwrap();
        let want: f32 = feat.iter().zip(&wrow).map(|(a, b)| a * b).sum();
        let got: f32 = logits.get(img).unwrap().get((y * 5 + xx) * 6 + k).unwrap().to_scalar().unwrap();
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }
}
