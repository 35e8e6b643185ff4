//! The whole oriented two-stage head on one feature map: [`OrientedHead`] with its
//! [`HeadConfig`], training targets, losses and detections.

use candle_core::Tensor;
use candle_nn::VarBuilder;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Result, RpnError};
use crate::roi_heads::{RoiConfig, RoiHeads, RoiStats};
use crate::rpn::{Proposal, Rpn, RpnConfig, RpnStats};
use crate::targets::{Detection, ImageTargets};

/// Settings of the whole head, as TOML:
///
/// ```toml
/// [rpn]
/// loss_lambda = 10.0
/// [rpn.anchors]
/// sizes = [8.0, 16.0, 32.0, 64.0, 128.0]
/// [roi]
/// num_classes = 1
/// nms_thresh_test = 0.2
/// ```
/// Every field has a default (see [`RpnConfig`], [`RoiConfig`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadConfig {
    /// The region proposal network.
    #[serde(default)]
    pub rpn: RpnConfig,
    /// The RoI stage.
    #[serde(default)]
    pub roi: RoiConfig,
}

impl HeadConfig {
    /// Parses a TOML document (missing fields take their defaults).
    pub fn from_toml(text: &str) -> Result<Self> {
        let cfg: Self = toml::from_str(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every range.
    pub fn validate(&self) -> Result<()> {
        self.rpn.validate().map_err(RpnError::Config)?;
        self.roi.validate().map_err(RpnError::Config)
    }
}

/// Counts from one loss evaluation, for logging.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossStats {
    /// Sampled RPN anchors.
    pub rpn: RpnStats,
    /// Sampled RoIs.
    pub roi: RoiStats,
    /// Proposals per image on average (before the ground truth is appended).
    pub mean_proposals: f32,
}

/// The loss terms; each a scalar tensor on the features' device.
#[derive(Debug)]
pub struct HeadLosses {
    /// `(1/N_cls) sum L_cls` over sampled anchors.
    pub rpn_cls: Tensor,
    /// `lambda (1/N_reg) sum p* L_reg` over foreground anchors.
    pub rpn_reg: Tensor,
    /// Softmax cross-entropy over sampled RoIs.
    pub roi_cls: Tensor,
    /// Smooth L1 of foreground RoIs' ground-truth-class deltas, over the sampled RoIs.
    pub roi_reg: Tensor,
    /// The sum of the four.
    pub total: Tensor,
    /// Sample counts.
    pub stats: LossStats,
}

/// The oriented two-stage head (rotated RPN + RoI stage) on a `(B, C, H, W)` map of a given
/// stride. Weight names: `rpn.*`, `roi.*`.
#[derive(Debug)]
pub struct OrientedHead {
    cfg: HeadConfig,
    rpn: Rpn,
    roi: RoiHeads,
    in_channels: usize,
}

impl OrientedHead {
    /// Builds the head for features with `in_channels` channels, `stride` image pixels per
    /// feature cell (16 for the paper's backbone).
    pub fn new(cfg: HeadConfig, in_channels: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let rpn = Rpn::new(cfg.rpn.clone(), in_channels, stride, vb.pp("rpn"))?;
        let roi = RoiHeads::new(cfg.roi.clone(), in_channels, stride, vb.pp("roi"))?;
        Ok(Self { cfg, rpn, roi, in_channels })
    }

    /// The configuration.
    pub fn config(&self) -> &HeadConfig {
        &self.cfg
    }

    /// Training losses. `features`: `(B, C, H, W)`; `image`: the input images `(B, Ci, H', W')`
    /// for `roi.image_pool` (else `None`); `image_size`: `(height, width)` of the input images
    /// in pixels; `targets`: one per image. Proposals come from the RPN in training
    /// mode (pre-NMS 12000, post-NMS 2000), detached; the RoI stage samples among them plus the
    /// ground truth. `rng` drives the anchor and RoI sampling.
    pub fn loss(
        &self,
        features: &Tensor,
        image: Option<&Tensor>,
        image_size: (usize, usize),
        targets: &[ImageTargets],
        rng: &mut impl Rng,
    ) -> Result<HeadLosses> {
        let (b, c, _h, _w) = features.dims4()?;
        self.check_channels(c);
        if targets.len() != b {
            return Err(RpnError::BatchMismatch { targets: targets.len(), batch: b });
        }
        self.validate_targets(targets)?;
        let out = self.rpn.forward(features)?;
        let (rpn_cls, rpn_reg, rpn_stats) = self.rpn.losses(&out, targets, rng)?;
        let proposals = self.rpn.proposals(&out, image_size, true)?;
        let mean_proposals = proposals.iter().map(Vec::len).sum::<usize>() as f32 / b.max(1) as f32;
        let (roi_cls, roi_reg, roi_stats) = self.roi.losses(features, image, &proposals, targets, rng)?;
        let total = (((&rpn_cls + &rpn_reg)? + &roi_cls)? + &roi_reg)?;
        Ok(HeadLosses {
            rpn_cls,
            rpn_reg,
            roi_cls,
            roi_reg,
            total,
            stats: LossStats { rpn: rpn_stats, roi: roi_stats, mean_proposals },
        })
    }

    /// Test-time proposals per image, best first (pre-NMS 6000, post-NMS 1000).
    /// `features`: `(B, C, H, W)`; `image_size`: `(height, width)`.
    pub fn proposals(&self, features: &Tensor, image_size: (usize, usize)) -> Result<Vec<Vec<Proposal>>> {
        let (_b, c, _h, _w) = features.dims4()?;
        self.check_channels(c);
        let out = self.rpn.forward(&features.detach())?;
        self.rpn.proposals(&out, image_size, false)
    }

    /// Detections per image, best first: at most `detections_per_image`, score above
    /// `score_thresh_test`, per-class NMS at `nms_thresh_test`. `features`: `(B, C, H, W)`;
    /// `image`: the input images for `roi.image_pool`; `image_size`: `(height, width)`.
    pub fn detect(
        &self,
        features: &Tensor,
        image: Option<&Tensor>,
        image_size: (usize, usize),
    ) -> Result<Vec<Vec<Detection>>> {
        let features = features.detach();
        let proposals = self.proposals(&features, image_size)?;
        self.roi_detect(&features, image, &proposals, image_size)
    }

    /// The RoI stage of [`OrientedHead::detect`] on given proposals (one list per image).
    pub fn roi_detect(
        &self,
        features: &Tensor,
        image: Option<&Tensor>,
        proposals: &[Vec<Proposal>],
        image_size: (usize, usize),
    ) -> Result<Vec<Vec<Detection>>> {
        self.roi.detect(&features.detach(), image, proposals, image_size)
    }

    fn check_channels(&self, c: usize) {
        assert_eq!(
            c, self.in_channels,
            "OrientedHead: features have {c} channels, the head was built for {}",
            self.in_channels
        );
    }

    fn validate_targets(&self, targets: &[ImageTargets]) -> Result<()> {
        let k = self.cfg.roi.num_classes as u32;
        for (image, t) in targets.iter().enumerate() {
            if t.boxes.len() != t.classes.len() {
                return Err(RpnError::Target {
                    image,
                    index: t.boxes.len().min(t.classes.len()),
                    reason: format!("{} boxes but {} classes", t.boxes.len(), t.classes.len()),
                });
            }
            for (index, (b, &c)) in t.boxes.iter().zip(&t.classes).enumerate() {
                if !b.to_array().iter().all(|v| v.is_finite()) || b.w <= 0.0 || b.h <= 0.0 {
                    return Err(RpnError::Target {
                        image,
                        index,
                        reason: format!("box {b:?} must be finite with positive sides"),
                    });
                }
                if c >= k {
                    return Err(RpnError::Target {
                        image,
                        index,
                        reason: format!("class {c} is not below num_classes = {k}"),
                    });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_defaults_and_overrides() {
        let cfg = HeadConfig::from_toml(
            "[rpn]\nloss_lambda = 2.5\n[rpn.anchors]\nsizes = [16.0, 32.0]\n[roi]\nnum_classes = 3\n",
        )
        .unwrap();
        assert_eq!(cfg.rpn.loss_lambda, 2.5);
        assert_eq!(cfg.rpn.anchors.sizes, vec![16.0, 32.0]);
        assert_eq!(cfg.rpn.anchors.angles, vec![0.0, 30.0, 60.0, 90.0]);
        assert_eq!(cfg.roi.num_classes, 3);
        assert_eq!(cfg.roi.batch_size_per_image, 128);
        assert_eq!(HeadConfig::from_toml("").unwrap(), HeadConfig::default());
        let text = toml::to_string(&HeadConfig::default()).unwrap();
        assert_eq!(HeadConfig::from_toml(&text).unwrap(), HeadConfig::default());
        assert!(HeadConfig::from_toml("[rpn]\nlambda = 1.0\n").is_err(), "unknown field");
        assert!(matches!(HeadConfig::from_toml("[rpn]\niou_thresholds = [0.8, 0.7]\n"), Err(RpnError::Config(_))));
    }
}
