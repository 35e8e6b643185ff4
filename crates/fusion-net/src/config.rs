//! The backbone's configuration: every number of Table I as a field with the paper as its
//! default, the fusion mode (Tables III and IV), presets by name (`paper`, `tiny`) and TOML files.
//!
//! Every section is `#[serde(default)]`: a TOML file gives only what differs from the paper.
//! Choices where Table I is ambiguous are recorded in docs/FUSION_NET.md.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Names accepted by [`FusionNetConfig::preset`].
pub const PRESETS: &[&str] = &["paper", "tiny"];

/// Errors reading or validating a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: cannot read the fusion-net config: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML for [`FusionNetConfig`] (the message names line and field).
    #[error("{path}: invalid fusion-net config: {source}")]
    Toml {
        /// The file.
        path: PathBuf,
        /// The parse error, with line and column.
        source: toml::de::Error,
    },
    /// A name that is neither a preset nor an existing file.
    #[error("unknown fusion-net preset {name:?} (expected one of {PRESETS:?} or a path to a TOML file)")]
    UnknownPreset {
        /// The name given.
        name: String,
    },
    /// A field has a value the network cannot be built with.
    #[error("{origin}: field `{field}` = {value}: expected {expected}")]
    Invalid {
        /// Where the config came from (a path or `preset <name>`).
        origin: String,
        /// The dotted field name, e.g. `block1.depth`.
        field: &'static str,
        /// The offending value, formatted.
        value: String,
        /// What would have been accepted.
        expected: &'static str,
    },
}

/// Where the Lidar BEV joins the radar (Table III: radar only against fusion; Table IV: early, late
/// and mid fusion).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fusion {
    /// Radar branch alone (Table III, "Ours (Radar only)"); the BEV is not used.
    RadarOnly,
    /// Radar and BEV stacked channel-wise (3 + 3 channels) into one branch (Table IV, "Early
    /// Fusion"; §IV-C).
    Early,
    /// Two independent branches concatenated after the PFS, no exchange between them (Table IV,
    /// "Late Fusion"; §IV-C).
    Late,
    /// The paper's method: additive attention after convolution blocks I and II adds the gated
    /// radar features to the radar branch; the branches are concatenated after the PFS.
    Mid,
    /// The Lidar BEV branch alone; the radar image is not used. A diagnostic the paper does not
    /// report: how much of the signal fusion could add the BEV carries by itself.
    LidarOnly,
}

/// How the PFS merges its dilated depthwise outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PfsMerge {
    /// Element-wise sum (default; docs/FUSION_NET.md).
    Sum,
    /// Element-wise mean.
    Mean,
    /// Channel concatenation followed by a 1x1 convolution back to the PFS width.
    Concat,
}

/// The whole backbone. Defaults are the paper's (Table I); see [`FusionNetConfig::tiny`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FusionNetConfig {
    /// Fusion mode (the paper's method is mid fusion: §III-B, Tables III and IV).
    pub fusion: Fusion,
    /// Input size and normalisation.
    pub input: InputConfig,
    /// Input block (Eq. 1).
    pub input_block: InputBlockConfig,
    /// Convolution block I.
    pub block1: Block1Config,
    /// Convolution block II.
    pub block2: Block2Config,
    /// Parallel forked structure.
    pub pfs: PfsConfig,
    /// Additive attention gates (mid fusion only).
    pub attention: AttentionConfig,
    /// Add each depthwise convolution's input to its output (ConvMixer's Eq. 2 residual; Table I
    /// draws none, so `false` is the literal reading; docs/FUSION_NET.md).
    pub residual: bool,
    /// Output channels of the 1x1 convolution that feeds the detection head (not given by the
    /// paper; 1024 = the PFS output width of one branch).
    pub out_channels: usize,
    /// BatchNorm epsilon (PyTorch/detectron2 default 1e-5).
    pub bn_eps: f64,
    /// BatchNorm running-statistics momentum (PyTorch default 0.1).
    pub bn_momentum: f64,
    /// Activation recomputation in training for the large units (convolution block II and the
    /// PFS): each keeps only its input for backward and runs its forward again there
    /// (`crate::recompute`). Same results, less memory, more compute (CPU only; a radfuse
    /// option, not the paper's). Off by default.
    pub recompute: bool,
    /// With `recompute`, recompute the units' 1x1 convolutions too. Off by default: the first
    /// forward keeps their products (two maps per unit) and backward replays them, so the
    /// recomputation reruns only the BatchNorms, depthwise convolutions and element-wise ops
    /// (`crate::recompute`). On: the least memory, at the cost of the products' FLOPs again.
    pub recompute_products: bool,
}

/// Input size and normalisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputConfig {
    /// Input height in pixels (the radar Cartesian image, 1152; Table I "1152x1152x3").
    pub height: usize,
    /// Input width in pixels (1152, Table I).
    pub width: usize,
    /// Radar channels (3: the grey image replicated, as the RADIATE SDK reads it as BGR).
    pub radar_channels: usize,
    /// Lidar BEV channels (3: occupancy, height, intensity; the paper's BEV).
    pub bev_channels: usize,
    /// Input normalisation, applied inside the network.
    pub normalization: NormalizationConfig,
}

/// `x_norm = (x * scale - mean) / std` per channel, on raw 0-255 inputs (u8 or f32).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NormalizationConfig {
    /// Multiplier applied first (1/255 maps u8 to [0, 1]; the paper does not say; detectron2's
    /// default would be scale 1, mean [103.53, 116.28, 123.675], std 1).
    pub scale: f32,
    /// Per-channel radar mean after scaling.
    pub radar_mean: [f32; 3],
    /// Per-channel radar standard deviation after scaling.
    pub radar_std: [f32; 3],
    /// Per-channel BEV mean after scaling.
    pub bev_mean: [f32; 3],
    /// Per-channel BEV standard deviation after scaling.
    pub bev_std: [f32; 3],
}

/// Input block (Table I, Eq. 1): `BN(ReLU(conv_{k x k, stride s}(x)))`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputBlockConfig {
    /// Patch convolution kernel (Table I: 16x16).
    pub kernel: usize,
    /// Patch convolution stride (Table I: 16; the backbone's output stride).
    pub stride: usize,
    /// Output channels (Table I: 3 -> 64).
    pub channels: usize,
}

/// Convolution block I (Table I): `[1x1 C, BN, k x k depthwise C, ReLU] x depth`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Block1Config {
    /// Width (Table I: 64 -> 256).
    pub channels: usize,
    /// Repetitions (Table I: x 3).
    pub depth: usize,
    /// Depthwise kernel size (Table I: 11x11; the paper's kernel-size ablation picks 11).
    pub kernel: usize,
}

/// Convolution block II (Table I): `[1x1 C, BN, k x k depthwise C, 1x1 C, ReLU] x depth`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Block2Config {
    /// Width (Table I: 256 -> 512).
    pub channels: usize,
    /// Repetitions (Table I: x 4).
    pub depth: usize,
    /// Depthwise kernel size (Table I: 11x11).
    pub kernel: usize,
}

/// Parallel forked structure (Table I): `[1x1 C, BN, k x k depthwise C at dilations d_1..d_n
/// (shared weights), merge, BN, 1x1 C_out, ReLU] x depth`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PfsConfig {
    /// Inner width of the forked depthwise convolutions (Table I: 1x1 512).
    pub channels: usize,
    /// Output width (Table I: 512 -> 1024).
    pub out_channels: usize,
    /// Repetitions (Table I: x 5).
    pub depth: usize,
    /// Depthwise kernel size (Table I: 11x11).
    pub kernel: usize,
    /// Dilations of the parallel branches (Table I: 2, 4 and 8).
    pub dilations: Vec<usize>,
    /// Share one depthwise weight across the dilations (the paper: "the same transformation
    /// parameters" with varying receptive fields).
    pub shared_weights: bool,
    /// How the branches merge (not given by the paper; sum by default).
    pub merge: PfsMerge,
}

/// Additive attention gate, `alpha = sigmoid(psi(ReLU(W_r x_r + W_l x_l + b)) + b_psi)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AttentionConfig {
    /// Intermediate channels of `W_r` and `W_l` as a divisor of the gated width (not given by the
    /// paper; 2 = Attention U-Net's F_int = F/2, where this gate comes from).
    pub reduction: usize,
}

impl Default for FusionNetConfig {
    fn default() -> Self {
        Self {
            fusion: Fusion::Mid,
            input: InputConfig::default(),
            input_block: InputBlockConfig::default(),
            block1: Block1Config::default(),
            block2: Block2Config::default(),
            pfs: PfsConfig::default(),
            attention: AttentionConfig::default(),
            residual: false,
            out_channels: 1024,
            bn_eps: 1e-5,
            bn_momentum: 0.1,
            recompute: false,
            recompute_products: false,
        }
    }
}

impl Default for InputConfig {
    fn default() -> Self {
        Self {
            height: 1152,
            width: 1152,
            radar_channels: 3,
            bev_channels: 3,
            normalization: NormalizationConfig::default(),
        }
    }
}

impl Default for NormalizationConfig {
    fn default() -> Self {
        Self { scale: 1.0 / 255.0, radar_mean: [0.0; 3], radar_std: [1.0; 3], bev_mean: [0.0; 3], bev_std: [1.0; 3] }
    }
}

impl Default for InputBlockConfig {
    fn default() -> Self {
        Self { kernel: 16, stride: 16, channels: 64 }
    }
}

impl Default for Block1Config {
    fn default() -> Self {
        Self { channels: 256, depth: 3, kernel: 11 }
    }
}

impl Default for Block2Config {
    fn default() -> Self {
        Self { channels: 512, depth: 4, kernel: 11 }
    }
}

impl Default for PfsConfig {
    fn default() -> Self {
        Self {
            channels: 512,
            out_channels: 1024,
            depth: 5,
            kernel: 11,
            dilations: vec![2, 4, 8],
            shared_weights: true,
            merge: PfsMerge::Sum,
        }
    }
}

impl Default for AttentionConfig {
    fn default() -> Self {
        Self { reduction: 2 }
    }
}

impl FusionNetConfig {
    /// Table I read literally (mid fusion, 1152x1152 input, no residual connections).
    pub fn paper() -> Self {
        Self::default()
    }

    /// The same structure, narrower and shallower, for CPU training in minutes. The input size
    /// (576x576, 36x36 features) is nominal, the size `radfuse model` reports: the network is
    /// fully convolutional, and the `tiny` training preset (cli) feeds it 512x512 crops of
    /// full-resolution frames and evaluates whole 1152x1152 frames.
    pub fn tiny() -> Self {
        Self {
            input: InputConfig { height: 576, width: 576, ..InputConfig::default() },
            input_block: InputBlockConfig { channels: 32, ..InputBlockConfig::default() },
            block1: Block1Config { channels: 64, depth: 1, kernel: 7 },
            block2: Block2Config { channels: 96, depth: 1, kernel: 7 },
            pfs: PfsConfig { channels: 96, out_channels: 128, depth: 1, kernel: 5, ..PfsConfig::default() },
            out_channels: 128,
            // ConvMixer's residual around each depthwise convolution: not in the paper (Table I
            // draws none), kept for this CPU preset, whose one-deep blocks train in minutes
            // (docs/FUSION_NET.md records the comparison).
            residual: true,
            ..Self::default()
        }
    }

    /// A built-in preset by name (`paper` or `tiny`).
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        match name {
            "paper" => Ok(Self::paper()),
            "tiny" => Ok(Self::tiny()),
            _ => Err(ConfigError::UnknownPreset { name: name.to_owned() }),
        }
    }

    /// Reads and validates a TOML file (missing fields take the paper's values).
    pub fn from_toml_file(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: path.to_owned(), source })?;
        let cfg: Self = toml::from_str(&text).map_err(|source| ConfigError::Toml { path: path.to_owned(), source })?;
        cfg.validate(&path.display().to_string())?;
        Ok(cfg)
    }

    /// A preset name, or else a path to a TOML file.
    pub fn from_name_or_path(name_or_path: &str) -> Result<Self, ConfigError> {
        if PRESETS.contains(&name_or_path) {
            return Self::preset(name_or_path);
        }
        let path = Path::new(name_or_path);
        if path.exists() {
            Self::from_toml_file(path)
        } else {
            Err(ConfigError::UnknownPreset { name: name_or_path.to_owned() })
        }
    }

    /// The resolved configuration as TOML (saved next to checkpoints).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("FusionNetConfig always serialises")
    }

    /// Input (height, width) in pixels.
    pub fn input_size(&self) -> (usize, usize) {
        (self.input.height, self.input.width)
    }

    /// Output stride of the backbone (the input block's stride).
    pub fn stride(&self) -> usize {
        self.input_block.stride
    }

    /// Feature-map (height, width) for the configured input.
    pub fn feature_size(&self) -> (usize, usize) {
        let (h, w) = self.input_size();
        let (k, s) = (self.input_block.kernel, self.input_block.stride);
        ((h - k) / s + 1, (w - k) / s + 1)
    }

    /// Checks every field the network depends on; `origin` names the source in errors.
    pub fn validate(&self, origin: &str) -> Result<(), ConfigError> {
        let invalid = |field: &'static str, value: String, expected: &'static str| ConfigError::Invalid {
            origin: origin.to_owned(),
            field,
            value,
            expected,
        };
        let positive: [(&'static str, usize); 14] = [
            ("input.height", self.input.height),
            ("input.width", self.input.width),
            ("input_block.kernel", self.input_block.kernel),
            ("input_block.stride", self.input_block.stride),
            ("input_block.channels", self.input_block.channels),
            ("block1.channels", self.block1.channels),
            ("block1.kernel", self.block1.kernel),
            ("block2.channels", self.block2.channels),
            ("block2.kernel", self.block2.kernel),
            ("pfs.channels", self.pfs.channels),
            ("pfs.out_channels", self.pfs.out_channels),
            ("pfs.kernel", self.pfs.kernel),
            ("attention.reduction", self.attention.reduction),
            ("out_channels", self.out_channels),
        ];
        for (field, value) in positive {
            if value == 0 {
                return Err(invalid(field, value.to_string(), "a positive integer"));
            }
        }
        for (field, value) in
            [("block1.depth", self.block1.depth), ("block2.depth", self.block2.depth), ("pfs.depth", self.pfs.depth)]
        {
            if value == 0 {
                return Err(invalid(field, value.to_string(), "at least 1 repetition"));
            }
        }
        if self.input.radar_channels != 3 {
            return Err(invalid(
                "input.radar_channels",
                self.input.radar_channels.to_string(),
                "3 (the grey radar image replicated)",
            ));
        }
        if self.input.bev_channels != 3 {
            return Err(invalid(
                "input.bev_channels",
                self.input.bev_channels.to_string(),
                "3 (occupancy, height, intensity)",
            ));
        }
        let (h, w) = self.input_size();
        let k = self.input_block.kernel;
        let s = self.input_block.stride;
        if h < k || w < k || (h - k) % s != 0 || (w - k) % s != 0 {
            return Err(invalid(
                "input.height/width",
                format!("{h}x{w}"),
                "a size with (size - input_block.kernel) a multiple of input_block.stride",
            ));
        }
        if self.pfs.dilations.is_empty() || self.pfs.dilations.contains(&0) {
            return Err(invalid(
                "pfs.dilations",
                format!("{:?}", self.pfs.dilations),
                "a non-empty list of dilations >= 1",
            ));
        }
        let n = &self.input.normalization;
        if !(n.scale.is_finite() && n.scale != 0.0) {
            return Err(invalid("input.normalization.scale", n.scale.to_string(), "a finite, non-zero number"));
        }
        for (field, std) in [("input.normalization.radar_std", n.radar_std), ("input.normalization.bev_std", n.bev_std)]
        {
            if std.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(invalid(field, format!("{std:?}"), "three positive standard deviations"));
            }
        }
        if self.bn_eps.is_nan() || self.bn_eps <= 0.0 {
            return Err(invalid("bn_eps", self.bn_eps.to_string(), "a positive number"));
        }
        if !(0.0..=1.0).contains(&self.bn_momentum) {
            return Err(invalid("bn_momentum", self.bn_momentum.to_string(), "a number in [0, 1]"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_preset_is_table_one() {
        let cfg = FusionNetConfig::preset("paper").unwrap();
        assert_eq!((cfg.input.height, cfg.input.width), (1152, 1152));
        assert_eq!((cfg.input_block.kernel, cfg.input_block.stride, cfg.input_block.channels), (16, 16, 64));
        assert_eq!((cfg.block1.channels, cfg.block1.depth, cfg.block1.kernel), (256, 3, 11));
        assert_eq!((cfg.block2.channels, cfg.block2.depth, cfg.block2.kernel), (512, 4, 11));
        assert_eq!((cfg.pfs.channels, cfg.pfs.out_channels, cfg.pfs.depth, cfg.pfs.kernel), (512, 1024, 5, 11));
        assert_eq!(cfg.pfs.dilations, vec![2, 4, 8]);
        assert_eq!(cfg.fusion, Fusion::Mid);
        assert_eq!(cfg.feature_size(), (72, 72));
        cfg.validate("paper").unwrap();
        FusionNetConfig::tiny().validate("tiny").unwrap();
    }

    #[test]
    fn toml_round_trip_and_partial_files() {
        let tiny = FusionNetConfig::tiny();
        let back: FusionNetConfig = toml::from_str(&tiny.to_toml_string()).unwrap();
        assert_eq!(back, tiny);
        let partial: FusionNetConfig = toml::from_str("fusion = \"late\"\n[block1]\nkernel = 7\n").unwrap();
        assert_eq!(partial.fusion, Fusion::Late);
        assert_eq!(partial.block1, Block1Config { kernel: 7, ..Block1Config::default() });
        assert_eq!(partial.block2, Block2Config::default());
    }

    #[test]
    fn bad_files_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("net.toml");
        std::fs::write(&path, "[block1]\ndepht = 2\n").unwrap();
        let err = FusionNetConfig::from_toml_file(&path).unwrap_err().to_string();
        assert!(err.contains("net.toml") && err.contains("depht"), "{err}");
        std::fs::write(&path, "[input]\nheight = 1000\n").unwrap();
        let err = FusionNetConfig::from_toml_file(&path).unwrap_err().to_string();
        assert!(err.contains("input.height/width") && err.contains("1000x1152"), "{err}");
        std::fs::write(&path, "[pfs]\ndilations = []\n").unwrap();
        assert!(FusionNetConfig::from_toml_file(&path).unwrap_err().to_string().contains("pfs.dilations"));
        let err = FusionNetConfig::from_name_or_path("nope").unwrap_err().to_string();
        assert!(err.contains("nope") && err.contains("paper"), "{err}");
        std::fs::write(&path, "fusion = \"middle\"\n").unwrap();
        assert!(FusionNetConfig::from_toml_file(&path).unwrap_err().to_string().contains("middle"));
    }
}
