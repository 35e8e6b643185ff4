//! The rotated RoI stage (detectron2 `RROIHeads` with `FastRCNNConvFCHead` and
//! `RotatedFastRCNNOutputLayers`): proposal sampling, ROIAlignRotated, the 2-FC box head, its
//! losses, and inference.
//!
//! Training: the ground truth is appended to each image's proposals, candidates are matched at
//! IoU 0.5 (no low-quality matches), 128 RoIs per image are sampled with at most 25% foreground,
//! pooled to `(R, C, 7, 7)`, flattened, passed through 2 FC 1024 + ReLU, and scored into `K + 1`
//! class logits (**background is the last index, `K`**, as in detectron2) and `5K` per-class
//! deltas (weights 10, 10, 5, 5, 1). Loss: softmax cross-entropy averaged over the sampled RoIs
//! plus smooth L1 on the ground-truth class's deltas of foreground RoIs, summed and divided by
//! the number of sampled RoIs (detectron2 `FastRCNNOutputLayers.losses`).
//! Inference: softmax, per-class boxes, score `> 0.05`, per-class rotated NMS (RADIATE baseline
//! 0.2), at most 100 detections per image.

use candle_core::{DType, Device, Tensor};
use candle_nn::{Init, Linear, VarBuilder};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::coder::{BoxCoder, ROI_WEIGHTS};
use crate::error::Result;
use crate::loss::smooth_l1;
use crate::matcher::{LABEL_FG, Matcher, iou_pairs_dense, sample_balanced};
use crate::nms::batched_nms_rotated;
use crate::roi_align::{RoiAlignConfig, roi_align_rotated};
use crate::rpn::Proposal;
use crate::targets::{Detection, ImageTargets};
use coco_eval::boxes::clip_to_image;
use coco_eval::obb::Obb;

/// RoI-stage settings; every default cites its source.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoiConfig {
    /// Foreground classes `K` (RADIATE baseline `ROI_HEADS.NUM_CLASSES = 1`, "vehicle").
    #[serde(default = "default_classes")]
    pub num_classes: usize,
    /// Foreground from this IoU with a ground truth (`ROI_HEADS.IOU_THRESHOLDS = [0.5]`).
    #[serde(default = "default_roi_iou")]
    pub iou_threshold: f32,
    /// RoIs sampled per image (the paper and RADIATE baseline `BATCH_SIZE_PER_IMAGE = 128`).
    #[serde(default = "default_roi_batch")]
    pub batch_size_per_image: usize,
    /// Largest foreground share (detectron2 `ROI_HEADS.POSITIVE_FRACTION = 0.25`; the paper gives
    /// only the 128 sampled RoIs, §IV-B).
    #[serde(default = "default_quarter")]
    pub positive_fraction: f32,
    /// Box-coding weights (RADIATE baseline `ROI_BOX_HEAD.BBOX_REG_WEIGHTS = (10, 10, 5, 5, 1)`).
    #[serde(default = "default_roi_weights")]
    pub bbox_reg_weights: [f32; 5],
    /// Smooth-L1 beta (detectron2 `ROI_BOX_HEAD.SMOOTH_L1_BETA = 0.0`, plain L1).
    #[serde(default)]
    pub smooth_l1_beta: f32,
    /// Weight of the box-regression term (detectron2 `BBOX_REG_LOSS_WEIGHT = 1.0`).
    #[serde(default = "default_one")]
    pub reg_loss_weight: f32,
    /// RoI pooling (7x7, adaptive sampling: detectron2 `ROI_BOX_HEAD` defaults).
    #[serde(default)]
    pub pooler: RoiAlignConfig,
    /// Fully connected layers (`ROI_BOX_HEAD.NUM_FC = 2`).
    #[serde(default = "default_num_fc")]
    pub num_fc: usize,
    /// Width of each FC layer (`ROI_BOX_HEAD.FC_DIM = 1024`).
    #[serde(default = "default_fc_dim")]
    pub fc_dim: usize,
    /// Detections need a class probability above this (`ROI_HEADS.SCORE_THRESH_TEST = 0.05`).
    #[serde(default = "default_score_thresh")]
    pub score_thresh_test: f32,
    /// Per-class rotated NMS threshold (RADIATE baseline `ROI_HEADS.NMS_THRESH_TEST = 0.2`,
    /// radiate_sdk vehicle_detection/train.py; detectron2's default is 0.5).
    #[serde(default = "default_nms_test")]
    pub nms_thresh_test: f32,
    /// Detections kept per image (`TEST.DETECTIONS_PER_IMAGE = 100`).
    #[serde(default = "default_dets")]
    pub detections_per_image: usize,
    /// Encode each ground truth in its representation closest in angle to its proposal
    /// ([`crate::coder::fold_angle_towards`]; radfuse's choice, detectron2 does not fold).
    #[serde(default = "crate::rpn::default_fold")]
    pub fold_target_angles: bool,
    /// Also pool the input image itself around each RoI and feed it to the box head beside
    /// the pooled features (radfuse's addition, off by default; docs/TRAINING.md). The
    /// backbone's stride-16 map puts a 31 x 15 px car in under two cells, which limits how
    /// finely the head can place its edges; the image keeps every pixel.
    #[serde(default)]
    pub image_pool: ImagePoolConfig,
    /// Channels of a thin feature map that the RoI stage pools instead of the backbone's map:
    /// a 1x1 convolution and ReLU from the backbone's `C` channels to these, computed once per
    /// image before ROIAlignRotated. 0 = off (the paper's head pools the backbone's map). The
    /// idea is Light-Head R-CNN's (Li et al. 2017, arXiv:1711.07264, section 3.2): the box
    /// head's first FC layer takes `C x 7 x 7` inputs per RoI, so for a small backbone it is
    /// most of a training step, and a thin map makes it and the pooling cheaper by `C / thin`.
    /// Light-Head forms its thin map with a large separable convolution; radfuse uses a 1x1
    /// convolution (docs/TRAINING.md).
    #[serde(default)]
    pub thin_channels: usize,
}

/// Settings of [`RoiConfig::image_pool`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImagePoolConfig {
    /// Pool the image at all (default off: the paper's head).
    #[serde(default)]
    pub enabled: bool,
    /// Channels of the image given to the head (1: the radar plane).
    #[serde(default = "default_image_channels")]
    pub channels: usize,
    /// Output bins per side.
    #[serde(default = "default_image_pooled")]
    pub pooled: usize,
    /// The pooled region is the RoI with its width and height times this, so the head sees
    /// the object's edges and a margin around them.
    #[serde(default = "default_image_context")]
    pub context: f32,
}

fn default_image_channels() -> usize {
    1
}
fn default_image_pooled() -> usize {
    7
}
fn default_image_context() -> f32 {
    1.5
}

impl Default for ImagePoolConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            channels: default_image_channels(),
            pooled: default_image_pooled(),
            context: default_image_context(),
        }
    }
}

fn default_classes() -> usize {
    1
}
fn default_roi_iou() -> f32 {
    0.5
}
fn default_roi_batch() -> usize {
    128
}
fn default_quarter() -> f32 {
    0.25
}
fn default_roi_weights() -> [f32; 5] {
    ROI_WEIGHTS
}
fn default_one() -> f32 {
    1.0
}
fn default_num_fc() -> usize {
    2
}
fn default_fc_dim() -> usize {
    1024
}
fn default_score_thresh() -> f32 {
    0.05
}
fn default_nms_test() -> f32 {
    0.2
}
fn default_dets() -> usize {
    100
}

impl Default for RoiConfig {
    fn default() -> Self {
        Self {
            num_classes: default_classes(),
            iou_threshold: default_roi_iou(),
            batch_size_per_image: default_roi_batch(),
            positive_fraction: default_quarter(),
            bbox_reg_weights: default_roi_weights(),
            smooth_l1_beta: 0.0,
            reg_loss_weight: default_one(),
            pooler: RoiAlignConfig::default(),
            num_fc: default_num_fc(),
            fc_dim: default_fc_dim(),
            score_thresh_test: default_score_thresh(),
            nms_thresh_test: default_nms_test(),
            detections_per_image: default_dets(),
            fold_target_angles: crate::rpn::default_fold(),
            image_pool: ImagePoolConfig::default(),
            thin_channels: 0,
        }
    }
}

impl RoiConfig {
    /// `image_pool` when enabled.
    pub fn image_pool(&self) -> Option<ImagePoolConfig> {
        self.image_pool.enabled.then_some(self.image_pool)
    }

    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.num_classes == 0 {
            return Err("roi.num_classes must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.iou_threshold) || !(0.0..=1.0).contains(&self.positive_fraction) {
            return Err("roi.iou_threshold and roi.positive_fraction must be in [0, 1]".into());
        }
        if self.batch_size_per_image == 0 || self.pooler.pooled == 0 || self.fc_dim == 0 {
            return Err("roi.batch_size_per_image, roi.pooler.pooled and roi.fc_dim must be positive".into());
        }
        if self.bbox_reg_weights.iter().any(|w| !(w.is_finite() && *w > 0.0)) {
            return Err(format!("roi.bbox_reg_weights {:?} must be positive", self.bbox_reg_weights));
        }
        if let Some(ip) = self.image_pool() {
            if ip.channels == 0 || ip.pooled == 0 || !(ip.context.is_finite() && ip.context > 0.0) {
                return Err(format!(
                    "roi.image_pool: channels and pooled must be positive and context > 0 (got {ip:?})"
                ));
            }
        }
        if self.smooth_l1_beta < 0.0 || self.reg_loss_weight < 0.0 || !(0.0..=1.0).contains(&self.nms_thresh_test) {
            return Err("roi.smooth_l1_beta and roi.reg_loss_weight must be >= 0, roi.nms_thresh_test in [0, 1]".into());
        }
        Ok(())
    }
}

/// `FastRCNNConvFCHead` (FC only) + `FastRCNNOutputLayers`. Weights `fc1..fcN`, `cls_score`,
/// `bbox_pred` (detectron2's names); FC layers with detectron2's `c2_xavier_fill`
/// (uniform, bound `sqrt(3 / fan_in)`), `cls_score` N(0, 0.01), `bbox_pred` N(0, 0.001), biases 0.
#[derive(Debug)]
pub struct BoxHead {
    fcs: Vec<Linear>,
    cls_score: Linear,
    bbox_pred: Linear,
    in_dim: usize,
}

impl BoxHead {
    /// A head on pooled features of `in_channels x pooled x pooled`, plus the pooled image
    /// (`channels x pooled x pooled` of `cfg.image_pool`) when set.
    pub fn new(cfg: &RoiConfig, in_channels: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let image_dim = cfg.image_pool().map_or(0, |ip| ip.channels * ip.pooled * ip.pooled);
        let in_dim = in_channels * cfg.pooler.pooled * cfg.pooler.pooled + image_dim;
        let mut fcs = Vec::with_capacity(cfg.num_fc);
        let mut dim = in_dim;
        for i in 0..cfg.num_fc {
            let bound = (3.0 / dim as f64).sqrt();
            let fvb = vb.pp(format!("fc{}", i + 1));
            let w = fvb.get_with_hints((cfg.fc_dim, dim), "weight", Init::Uniform { lo: -bound, up: bound })?;
            let b = fvb.get_with_hints(cfg.fc_dim, "bias", Init::Const(0.0))?;
            fcs.push(Linear::new(w, Some(b)));
            dim = cfg.fc_dim;
        }
        let k = cfg.num_classes;
        let cvb = vb.pp("cls_score");
        let cls_score = Linear::new(
            cvb.get_with_hints((k + 1, dim), "weight", Init::Randn { mean: 0.0, stdev: 0.01 })?,
            Some(cvb.get_with_hints(k + 1, "bias", Init::Const(0.0))?),
        );
        let bvb = vb.pp("bbox_pred");
        let bbox_pred = Linear::new(
            bvb.get_with_hints((5 * k, dim), "weight", Init::Randn { mean: 0.0, stdev: 0.001 })?,
            Some(bvb.get_with_hints(5 * k, "bias", Init::Const(0.0))?),
        );
        Ok(Self { fcs, cls_score, bbox_pred, in_dim })
    }

    /// `pooled`: `(R, C, P, P)`; `image`: the pooled image `(R, Ci, Q, Q)` when the head was
    /// built with `image_pool`. Returns class logits `(R, K + 1)` (background at index `K`) and
    /// per-class deltas `(R, 5K)` (class `c` at columns `5c..5c + 5`).
    pub fn forward(&self, pooled: &Tensor, image: Option<&Tensor>) -> candle_core::Result<(Tensor, Tensor)> {
        let (r, c, p, q) = pooled.dims4()?;
        let mut x = pooled.reshape((r, c * p * q))?;
        if let Some(image) = image {
            x = Tensor::cat(&[&x, &image.flatten_from(1)?], 1)?;
        }
        assert_eq!(
            x.dim(1)?,
            self.in_dim,
            "BoxHead: pooled features {:?} (image {:?}) do not flatten to {}",
            pooled.dims(),
            image.map(|i| i.dims().to_vec()),
            self.in_dim
        );
        for fc in &self.fcs {
            x = tensor_ops::relu(&crate::linear::linear(fc, &x)?)?;
        }
        Ok((crate::linear::linear(&self.cls_score, &x)?, crate::linear::linear(&self.bbox_pred, &x)?))
    }
}

/// Counts from one RoI-stage loss evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RoiStats {
    /// Foreground RoIs sampled, whole batch.
    pub fg: usize,
    /// Background RoIs sampled, whole batch.
    pub bg: usize,
}

/// The RoI stage.
#[derive(Debug)]
pub struct RoiHeads {
    cfg: RoiConfig,
    /// The 1x1 convolution to the thin map (`thin.weight` `(C_thin, C, 1, 1)`, `thin.bias`),
    /// when `cfg.thin_channels > 0`.
    thin: Option<(Tensor, Tensor)>,
    head: BoxHead,
    spatial_scale: f32,
}

impl RoiHeads {
    /// An RoI stage on `in_channels` features at `stride` pixels per cell.
    pub fn new(cfg: RoiConfig, in_channels: usize, stride: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let (thin, pooled_channels) = if cfg.thin_channels > 0 {
            // Kaiming-uniform weights (He et al. 2015; fan-in C, gain sqrt(2) for the ReLU), bias 0.
            let bound = (6.0 / in_channels as f64).sqrt();
            let tvb = vb.pp("thin");
            let w = tvb.get_with_hints(
                (cfg.thin_channels, in_channels, 1, 1),
                "weight",
                Init::Uniform { lo: -bound, up: bound },
            )?;
            let b = tvb.get_with_hints(cfg.thin_channels, "bias", Init::Const(0.0))?;
            (Some((w, b)), cfg.thin_channels)
        } else {
            (None, in_channels)
        };
        let head = BoxHead::new(&cfg, pooled_channels, vb)?;
        Ok(Self { cfg, thin, head, spatial_scale: 1.0 / stride as f32 })
    }

    /// The map the RoIs are pooled from: `features` `(B, C, H, W)` itself, or its thin map
    /// `(B, C_thin, H, W)` (`relu(W x + b)` at every cell) when `thin_channels` is set.
    fn pooling_map(&self, features: &Tensor) -> candle_core::Result<Tensor> {
        let Some((w, b)) = &self.thin else {
            return Ok(features.clone());
        };
        let (bsz, c, h, wd) = features.dims4()?;
        let ct = w.dim(0)?;
        let y = tensor_ops::shared_weight_matmul(&w.reshape((ct, c))?, &features.reshape((bsz, c, h * wd))?)?;
        tensor_ops::relu(&tensor_ops::add_bias(&y.reshape((bsz, ct, h, wd))?, b, 1)?)
    }

    /// The configuration.
    pub fn config(&self) -> &RoiConfig {
        &self.cfg
    }

    /// The pooled image `(R, Ci, Q, Q)` around `rois` (`(R, 6)`), when `image_pool` is set.
    /// `image`: `(B, Ci, H, W)` in image pixels.
    fn pool_image(&self, image: Option<&Tensor>, rois: &Tensor) -> Result<Option<Tensor>> {
        let Some(ip) = self.cfg.image_pool() else {
            return Ok(None);
        };
        let Some(image) = image else {
            return Err(crate::error::RpnError::Config(
                "roi.image_pool is set but no image was given to the RoI stage".into(),
            ));
        };
        let (_, ci, _, _) = image.dims4()?;
        if ci != ip.channels {
            return Err(crate::error::RpnError::Config(format!(
                "roi.image_pool.channels = {} but the image has {ci} channels",
                ip.channels
            )));
        }
        let scale = Tensor::from_vec(vec![1f32, 1.0, 1.0, ip.context, ip.context, 1.0], (1, 6), rois.device())?;
        let context = rois.broadcast_mul(&scale)?;
        let cfg = RoiAlignConfig { pooled: ip.pooled, sampling_ratio: 0 };
        Ok(Some(roi_align_rotated(&image.detach(), &context, 1.0, cfg)?))
    }

    /// The RoI losses `(cls, reg)` (scalars) for `features` `(B, C, H, W)` (and the input
    /// `image` `(B, Ci, H', W')` for `image_pool`), the RPN's `proposals` per image and the
    /// `targets` (validated by the caller).
    pub fn losses(
        &self,
        features: &Tensor,
        image: Option<&Tensor>,
        proposals: &[Vec<Proposal>],
        targets: &[ImageTargets],
        rng: &mut impl Rng,
    ) -> Result<(Tensor, Tensor, RoiStats)> {
        let k = self.cfg.num_classes;
        let coder = BoxCoder::new(self.cfg.bbox_reg_weights);
        let matcher =
            Matcher { bg_below: self.cfg.iou_threshold, fg_from: self.cfg.iou_threshold, allow_low_quality: false };
        let mut rois: Vec<f32> = Vec::new();
        let mut classes: Vec<u32> = Vec::new();
        let mut fg_rows: Vec<u32> = Vec::new();
        let mut reg_targets: Vec<f32> = Vec::new();
        let mut stats = RoiStats::default();
        for (img, (props, t)) in proposals.iter().zip(targets).enumerate() {
            let mut cands: Vec<Obb> = props.iter().map(|p| p.obb).collect();
            cands.extend_from_slice(&t.boxes);
            let m = matcher.run(t.boxes.len(), cands.len(), &iou_pairs_dense(&t.boxes, &cands));
            let gt_class: Vec<u32> = (0..cands.len())
                .map(|i| if m.labels[i] == LABEL_FG { t.classes[m.gt_index[i]] } else { k as u32 })
                .collect();
            let (fg, bg) = sample_balanced(
                &gt_class,
                |c| c != k as u32,
                |c| c == k as u32,
                self.cfg.batch_size_per_image,
                self.cfg.positive_fraction,
                rng,
            );
            stats.fg += fg.len();
            stats.bg += bg.len();
            for &i in fg.iter().chain(&bg) {
                let b = cands[i];
                if gt_class[i] != k as u32 {
                    fg_rows.push((classes.len() * k) as u32 + gt_class[i]);
                    let gt = &t.boxes[m.gt_index[i]];
                    let gt = if self.cfg.fold_target_angles { crate::coder::fold_angle_towards(&b, gt) } else { *gt };
                    reg_targets.extend(coder.encode(&b, &gt));
                }
                rois.extend([img as f32, b.cx, b.cy, b.w, b.h, b.angle]);
                classes.push(gt_class[i]);
            }
        }
        let dev = features.device();
        let n = classes.len();
        if n == 0 {
            let zero = (features.sum_all()? * 0.0)?;
            return Ok((zero.clone(), zero, stats));
        }
        let rois = Tensor::from_vec(rois, (n, 6), dev)?;
        let pooled = roi_align_rotated(&self.pooling_map(features)?, &rois, self.spatial_scale, self.cfg.pooler)?;
        let pooled_image = self.pool_image(image, &rois)?;
        let (logits, deltas) = self.head.forward(&pooled, pooled_image.as_ref())?;
        let cls = candle_nn::loss::cross_entropy(&logits, &Tensor::from_vec(classes, n, dev)?)?;
        let reg = if fg_rows.is_empty() {
            (deltas.sum_all()? * 0.0)?
        } else {
            let f = fg_rows.len();
            let picked = deltas.reshape((n * k, 5))?.index_select(&Tensor::from_vec(fg_rows, f, dev)?, 0)?;
            let diff = (picked - Tensor::from_vec(reg_targets, (f, 5), dev)?)?;
            (smooth_l1(&diff, self.cfg.smooth_l1_beta)?.sum_all()? * (f64::from(self.cfg.reg_loss_weight) / n as f64))?
        };
        Ok((cls, reg, stats))
    }

    /// Detections per image from `features` `(B, C, H, W)` (and the input `image` for
    /// `image_pool`) and the RPN's test-time `proposals`; `image_size` is `(height, width)`.
    /// Boxes are clipped like detectron2's (nearly horizontal ones only), then
    /// score-thresholded, per-class NMSed and cut to `detections_per_image`.
    pub fn detect(
        &self,
        features: &Tensor,
        image: Option<&Tensor>,
        proposals: &[Vec<Proposal>],
        image_size: (usize, usize),
    ) -> Result<Vec<Vec<Detection>>> {
        let k = self.cfg.num_classes;
        let mut rois: Vec<f32> = Vec::new();
        for (img, props) in proposals.iter().enumerate() {
            for p in props {
                rois.extend([img as f32, p.obb.cx, p.obb.cy, p.obb.w, p.obb.h, p.obb.angle]);
            }
        }
        let n = rois.len() / 6;
        if n == 0 {
            return Ok(vec![Vec::new(); proposals.len()]);
        }
        let rois = Tensor::from_vec(rois, (n, 6), features.device())?;
        let pooled =
            roi_align_rotated(&self.pooling_map(&features.detach())?, &rois, self.spatial_scale, self.cfg.pooler)?;
        let pooled_image = self.pool_image(image, &rois)?;
        let (logits, deltas) = self.head.forward(&pooled, pooled_image.as_ref())?;
        let probs: Vec<f32> = candle_nn::ops::softmax_last_dim(&logits)?
            .to_device(&Device::Cpu)?
            .to_dtype(DType::F32)?
            .flatten_all()?
            .to_vec1()?;
        let deltas: Vec<f32> = deltas.to_device(&Device::Cpu)?.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
        let coder = BoxCoder::new(self.cfg.bbox_reg_weights);
        let mut out = Vec::with_capacity(proposals.len());
        let mut row = 0;
        for props in proposals {
            let mut boxes = Vec::new();
            let mut scores = Vec::new();
            let mut labels = Vec::new();
            for p in props {
                for c in 0..k {
                    let score = probs[row * (k + 1) + c];
                    if score > self.cfg.score_thresh_test {
                        let d = &deltas[(row * k + c) * 5..][..5];
                        let b = clip_to_image(&coder.decode(&p.obb, [d[0], d[1], d[2], d[3], d[4]]), image_size, 1.0);
                        if b.to_array().iter().all(|v| v.is_finite()) {
                            boxes.push(b);
                            scores.push(score);
                            labels.push(c as u32);
                        }
                    }
                }
                row += 1;
            }
            let keep = batched_nms_rotated(&boxes, &scores, &labels, self.cfg.nms_thresh_test);
            out.push(
                keep.into_iter()
                    .take(self.cfg.detections_per_image)
                    .map(|i| Detection { obb: boxes[i], class: labels[i], score: scores[i] })
                    .collect(),
            );
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::VarMap;

    #[test]
    fn image_pool_feeds_the_image_around_each_roi_to_the_head() {
        let dev = Device::Cpu;
        let cfg = RoiConfig {
            fc_dim: 8,
            score_thresh_test: 0.0,
            image_pool: ImagePoolConfig { enabled: true, ..ImagePoolConfig::default() },
            ..RoiConfig::default()
        };
        let map = VarMap::new();
        let heads = RoiHeads::new(cfg, 4, 4, VarBuilder::from_varmap(&map, DType::F32, &dev)).unwrap();
        // fc1 takes 4 x 7 x 7 features plus 1 x 7 x 7 image bins.
        let fc1 = map.data().lock().unwrap()["fc1.weight"].dims().to_vec();
        assert_eq!(fc1, vec![8, 4 * 49 + 49]);
        // Candle's random init is unseeded: with it, every ReLU unit can come out dead for
        // this input and the scores stop depending on anything. Fixed weights instead: positive
        // fc weights keep every unit alive for a non-negative input, and the two class rows
        // differ so that a change of the hidden units moves the score.
        for (name, var) in map.data().lock().unwrap().iter() {
            let dims = var.dims().to_vec();
            let n: usize = dims.iter().product();
            let values: Vec<f32> = match name.as_str() {
                n_ if n_.starts_with("fc") && n_.ends_with("weight") => {
                    (0..n).map(|i| 0.01 + 0.001 * (i % 7) as f32).collect()
                }
                "cls_score.weight" => (0..n).map(|i| if i < dims[1] { 0.5 } else { -0.5 }).collect(),
                _ => vec![0.0; n],
            };
            var.set(&Tensor::from_vec(values, dims, &dev).unwrap()).unwrap();
        }
        let features = Tensor::zeros((1, 4, 16, 16), DType::F32, &dev).unwrap();
        let proposals = vec![vec![Proposal { obb: Obb::new(32.0, 30.0, 20.0, 10.0, 0.0), logit: 0.0 }]];
        assert!(matches!(heads.detect(&features, None, &proposals, (64, 64)), Err(crate::error::RpnError::Config(_))));
        // With zero features, the scores depend on the image alone: a bright patch under the
        // RoI changes them, one far outside its context does not.
        let score = |patch: (usize, usize)| {
            let mut pixels = vec![0f32; 64 * 64];
            for y in patch.1..patch.1 + 4 {
                for x in patch.0..patch.0 + 4 {
                    pixels[y * 64 + x] = 1.0;
                }
            }
            let image = Tensor::from_vec(pixels, (1, 1, 64, 64), &dev).unwrap();
            heads.detect(&features, Some(&image), &proposals, (64, 64)).unwrap()[0][0].score
        };
        let (blank, under, far) = (score((60, 0)), score((30, 28)), score((0, 60)));
        assert_eq!(blank, far);
        assert_ne!(blank, under);
    }

    #[test]
    fn the_thin_map_is_a_relu_of_a_1x1_convolution_and_trains() {
        use rand::SeedableRng;
        let dev = Device::Cpu;
        let cfg = RoiConfig { fc_dim: 8, thin_channels: 3, ..RoiConfig::default() };
        let map = VarMap::new();
        let heads = RoiHeads::new(cfg, 5, 4, VarBuilder::from_varmap(&map, DType::F32, &dev)).unwrap();
        {
            let vars = map.data().lock().unwrap();
            assert_eq!(vars["thin.weight"].dims(), [3, 5, 1, 1]);
            assert_eq!(vars["thin.bias"].dims(), [3]);
            // fc1 takes the thin map's 3 x 7 x 7 bins, not the backbone's 5 x 7 x 7.
            assert_eq!(vars["fc1.weight"].dims(), [8, 3 * 49]);
            let bias = Tensor::new(&[0.1f32, -0.2, 0.3], &dev).unwrap();
            vars["thin.bias"].set(&bias).unwrap();
        }
        // The map against the sum written out: relu(b[o] + sum_c w[o, c] x[c]) at every cell.
        let x: Vec<f32> = (0..2 * 5 * 6 * 4).map(|i| ((i * 37 % 23) as f32 - 11.0) / 7.0).collect();
        let features = Tensor::from_vec(x.clone(), (2, 5, 6, 4), &dev).unwrap();
        let thin = heads.pooling_map(&features).unwrap();
        assert_eq!(thin.dims(), [2, 3, 6, 4]);
        let got: Vec<f32> = thin.flatten_all().unwrap().to_vec1().unwrap();
        let (w, b) = heads.thin.as_ref().unwrap();
        let w: Vec<f32> = w.flatten_all().unwrap().to_vec1().unwrap();
        let b: Vec<f32> = b.to_vec1().unwrap();
        for n in 0..2 {
            for o in 0..3 {
                for cell in 0..24 {
                    let sum: f32 = b[o] + (0..5).map(|c| w[o * 5 + c] * x[(n * 5 + c) * 24 + cell]).sum::<f32>();
                    let v = got[(n * 3 + o) * 24 + cell];
                    assert!((v - sum.max(0.0)).abs() < 1e-5, "image {n} channel {o} cell {cell}: {v} vs {sum}");
                }
            }
        }
        // The RoI losses reach the map's weights.
        let target = ImageTargets { boxes: vec![Obb::new(10.0, 12.0, 8.0, 4.0, 0.0)], classes: vec![0] };
        let proposals = vec![vec![Proposal { obb: Obb::new(11.0, 12.0, 8.0, 4.0, 0.0), logit: 0.0 }], vec![]];
        let targets = [target.clone(), ImageTargets { boxes: vec![], classes: vec![] }];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (cls, reg, stats) = heads.losses(&features, None, &proposals, &targets, &mut rng).unwrap();
        assert!(stats.fg > 0);
        let grads = (cls + reg).unwrap().backward().unwrap();
        let vars = map.data().lock().unwrap();
        let g = grads.get(vars["thin.weight"].as_tensor()).expect("a gradient for thin.weight");
        assert!(g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0);
    }
}
