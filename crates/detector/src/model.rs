//! The whole detector: the fusion-net backbone under the rpn-obb oriented head, built from a
//! [`ModelConfig`], its weights in one `VarMap` (seeded initialisation), checkpoint loading,
//! and the conversion of prepared u8 planes to inputs.

use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use fusion_net::{Fusion, FusionNet, FusionNetConfig};
use rand_chacha::ChaCha8Rng;
use rpn_obb::{Detection, HeadConfig, HeadLosses, ImageTargets, OrientedHead};
use serde::{Deserialize, Serialize};

use crate::error::{DetectorError, Result};
use crate::init::SeededInit;

/// What a detector is made of: the backbone (Table I of the paper) and the oriented head. In
/// a training config these are the `[backbone]` and `[head]` tables; other tables are ignored
/// when a model config is read from one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// The fusion-net backbone.
    pub backbone: FusionNetConfig,
    /// The rpn-obb head.
    pub head: HeadConfig,
}

impl ModelConfig {
    /// The `[backbone]` and `[head]` tables of a TOML document (a saved training config).
    pub fn from_toml_str(text: &str) -> Result<Self> {
        toml::from_str(text).map_err(|e| DetectorError::Config(e.to_string()))
    }
}

/// Backbone + head with their variables. Weight names: `backbone.*`, `head.rpn.*`,
/// `head.roi.*`.
pub struct Detector {
    /// Every variable, BatchNorm running statistics included.
    pub varmap: VarMap,
    /// The fusion-net backbone.
    pub backbone: FusionNet,
    /// The oriented two-stage head.
    pub head: OrientedHead,
    /// Drop the detections that overlap the ego vehicle's outline by more than
    /// [`crate::evaluate::EGO_OVERLAP_MAX`] of their area ([`crate::evaluate::drop_inside_ego`])
    /// in [`crate::evaluate::infer`] and [`crate::detect_sequence`]; on by default (RADIATE
    /// never annotates the ego, and no road user can stand inside it).
    pub ego_exclusion: bool,
    /// Where the tensors live.
    pub device: Device,
}

impl Detector {
    /// Builds a freshly initialised detector; initial weights depend only on `seed`.
    pub fn new(cfg: &ModelConfig, seed: u64, device: &Device) -> Result<Self> {
        let varmap = VarMap::new();
        let backend: Box<dyn candle_nn::var_builder::SimpleBackend> = Box::new(SeededInit::new(varmap.clone(), seed));
        let vb = VarBuilder::from_backend(backend, DType::F32, device.clone());
        let backbone = FusionNet::new(&cfg.backbone, vb.pp("backbone"))?;
        let head = OrientedHead::new(cfg.head.clone(), backbone.out_channels(), backbone.stride(), vb.pp("head"))?;
        Ok(Self { varmap, backbone, head, ego_exclusion: true, device: device.clone() })
    }

    /// Builds the detector and loads its weights from `checkpoint_dir`: the weight average
    /// (`average.safetensors`, `run.average_from`) when the checkpoint has one, else
    /// `model.safetensors`.
    pub fn load(cfg: &ModelConfig, checkpoint_dir: &Path, device: &Device) -> Result<Self> {
        let mut det = Self::new(cfg, 0, device)?;
        let path = crate::checkpoint::weights_file(checkpoint_dir);
        det.varmap.load(&path).map_err(|e| DetectorError::Weights { path: path.clone(), reason: e.to_string() })?;
        Ok(det)
    }

    /// Trainable variables by name (BatchNorm running statistics left out).
    pub fn trainable(&self) -> Vec<(String, Var)> {
        let data = self.varmap.data().lock().expect("VarMap lock poisoned");
        let mut vars: Vec<(String, Var)> = data
            .iter()
            .filter(|(name, _)| !(name.ends_with(".running_mean") || name.ends_with(".running_var")))
            .map(|(n, v)| (n.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
    }

    /// Whether the backbone reads the Lidar BEV.
    pub fn uses_bev(&self) -> bool {
        self.backbone.config().fusion != Fusion::RadarOnly
    }

    /// Input tensors from planes: radar (B, H, W) u8 -> (B, 1, H, W); BEV (B, 3, H, W) u8.
    pub fn inputs(&self, radar: &[u8], bev: &[u8], b: usize, h: usize, w: usize) -> Result<(Tensor, Option<Tensor>)> {
        let radar = Tensor::from_slice(radar, (b, 1, h, w), &self.device)?;
        let bev = if self.uses_bev() { Some(Tensor::from_slice(bev, (b, 3, h, w), &self.device)?) } else { None };
        Ok((radar, bev))
    }

    /// Training losses for one batch. radar: (B, 1, H, W), bev: (B, 3, H, W) or `None` for
    /// radar only.
    pub fn loss(
        &self,
        radar: &Tensor,
        bev: Option<&Tensor>,
        targets: &[ImageTargets],
        rng: &mut ChaCha8Rng,
    ) -> Result<HeadLosses> {
        let (_, _, h, w) = radar.dims4()?;
        let features = self.backbone.forward_t(radar, bev, true)?;
        let image = self.head_image(radar)?;
        Ok(self.head.loss(&features, image.as_ref(), (h, w), targets, rng)?)
    }

    /// Detections per image (inference mode: BatchNorm running statistics).
    pub fn detect(&self, radar: &Tensor, bev: Option<&Tensor>) -> Result<Vec<Vec<Detection>>> {
        let (_, _, h, w) = radar.dims4()?;
        let features = self.backbone.forward_t(radar, bev, false)?;
        let image = self.head_image(radar)?;
        Ok(self.head.detect(&features, image.as_ref(), (h, w))?)
    }

    /// The radar image the RoI stage pools beside the features (`head.roi.image_pool`):
    /// `(B, 1, H, W)` f32, u8 values times the backbone's `normalization.scale`.
    fn head_image(&self, radar: &Tensor) -> Result<Option<Tensor>> {
        if self.head.config().roi.image_pool().is_none() {
            return Ok(None);
        }
        let scale = f64::from(self.backbone.config().input.normalization.scale);
        Ok(Some((radar.to_dtype(DType::F32)? * scale)?))
    }
}
