//! The network of Table I: input block, convolution blocks I and II, the PFS, the additive
//! attention gate, one branch, and the two-branch [`FusionNet`] with its fusion modes.
//!
//! Weight names nest as `radar.block1.0.pw.weight`, `lidar.pfs.2.bn2.running_mean`,
//! `attention1.w_r.weight`, `fusion.weight` (the early-fusion branch is `early`).

use candle_core::{DType, Module, Result, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

use crate::batch_norm::BatchNorm2d as BatchNorm;

use crate::config::{Fusion, FusionNetConfig, PfsMerge};
use crate::layers::{Conv1x1, DepthwiseConv, PatchConv, batch_norm};
use crate::recompute::{Recomputable, checkpoint};

/// Input block (Eq. 1): `BN(ReLU(conv_{k x k, stride s}(x)))`.
#[derive(Debug, Clone)]
pub struct InputBlock {
    conv: PatchConv,
    bn: BatchNorm,
    cout: usize,
}

impl InputBlock {
    /// `cin -> cfg.input_block.channels`; weights under `vb` as `conv` and `bn`.
    pub fn new(cin: usize, cfg: &FusionNetConfig, vb: VarBuilder) -> Result<Self> {
        let ib = &cfg.input_block;
        Ok(Self {
            conv: PatchConv::new(cin, ib.channels, ib.kernel, ib.stride, vb.pp("conv"))?,
            bn: batch_norm(ib.channels, cfg.bn_eps, cfg.bn_momentum, vb.pp("bn"))?,
            cout: ib.channels,
        })
    }

    /// x: (B, C_in, H, W), normalised. Returns (B, C, H/s, W/s).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let out = tensor_ops::relu(&self.conv.forward(x)?)?;
        let out = self.bn.forward_t(&out, train)?;
        assert_eq!(out.dim(1)?, self.cout, "input block: output {:?}", out.dims());
        Ok(out)
    }
}

fn check_channels(what: &str, x: &Tensor, expected: usize) -> Result<()> {
    let (_b, c, _h, _w) = x.dims4()?;
    assert_eq!(c, expected, "{what}: input {:?} has {c} channels, expected {expected}", x.dims());
    Ok(())
}

/// One repetition of convolution block I: `ReLU(dw(h) [+ h])` with `h = BN(1x1(x))`.
#[derive(Debug, Clone)]
pub struct Block1Unit {
    pw: Conv1x1,
    bn: BatchNorm,
    dw: DepthwiseConv,
    cin: usize,
    residual: bool,
}

impl Block1Unit {
    /// `cin -> cfg.block1.channels`.
    pub fn new(cin: usize, cfg: &FusionNetConfig, vb: VarBuilder) -> Result<Self> {
        let c = cfg.block1.channels;
        Ok(Self {
            pw: Conv1x1::new(cin, c, false, vb.pp("pw"))?,
            bn: batch_norm(c, cfg.bn_eps, cfg.bn_momentum, vb.pp("bn"))?,
            dw: DepthwiseConv::new(c, cfg.block1.kernel, true, vb.pp("dw"))?,
            cin,
            residual: cfg.residual,
        })
    }

    /// x: (B, C_in, H, W). Returns (B, C, H, W).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        check_channels("block I unit", x, self.cin)?;
        let h = self.bn.forward_t(&self.pw.forward(x)?, train)?;
        let d = self.dw.forward_dilated(&h, 1)?;
        let d = if self.residual { (d + h)? } else { d };
        tensor_ops::relu(&d)
    }
}

/// One repetition of convolution block II: `ReLU(1x1(dw(h) [+ h]))` with `h = BN(1x1(x))`.
#[derive(Debug, Clone)]
pub struct Block2Unit {
    pw1: Conv1x1,
    bn: BatchNorm,
    dw: DepthwiseConv,
    pw2: Conv1x1,
    cin: usize,
    residual: bool,
}

impl Block2Unit {
    /// `cin -> cfg.block2.channels`.
    pub fn new(cin: usize, cfg: &FusionNetConfig, vb: VarBuilder) -> Result<Self> {
        let c = cfg.block2.channels;
        Ok(Self {
            pw1: Conv1x1::new(cin, c, false, vb.pp("pw1"))?,
            bn: batch_norm(c, cfg.bn_eps, cfg.bn_momentum, vb.pp("bn"))?,
            dw: DepthwiseConv::new(c, cfg.block2.kernel, true, vb.pp("dw"))?,
            pw2: Conv1x1::new(c, c, true, vb.pp("pw2"))?,
            cin,
            residual: cfg.residual,
        })
    }

    /// x: (B, C_in, H, W). Returns (B, C, H, W).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        check_channels("block II unit", x, self.cin)?;
        let h = self.bn.forward_t(&self.pw1.forward(x)?, train)?;
        let d = self.dw.forward_dilated(&h, 1)?;
        let d = if self.residual { (d + h)? } else { d };
        tensor_ops::relu(&self.pw2.forward(&d)?)
    }
}

impl Recomputable for Block2Unit {
    fn forward_train(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_t(x, true)
    }

    fn params(&self) -> Vec<Tensor> {
        [self.pw1.params(), self.bn.params(), self.dw.params(), self.pw2.params()].concat()
    }
}

/// One repetition of the parallel forked structure:
/// `ReLU(1x1(BN(merge_d(dw_d(h)) [+ h])))` with `h = BN(1x1(x))`, `d` over the dilations, and
/// one depthwise weight shared by all dilations (unless `pfs.shared_weights = false`).
#[derive(Debug, Clone)]
pub struct PfsUnit {
    pw1: Conv1x1,
    bn1: BatchNorm,
    /// One depthwise conv when shared, else one per dilation.
    dws: Vec<DepthwiseConv>,
    dilations: Vec<usize>,
    merge: PfsMerge,
    /// The 1x1 convolution after a concatenating merge.
    merge_conv: Option<Conv1x1>,
    bn2: BatchNorm,
    pw2: Conv1x1,
    cin: usize,
    residual: bool,
}

impl PfsUnit {
    /// `cin -> cfg.pfs.out_channels` through `cfg.pfs.channels`.
    pub fn new(cin: usize, cfg: &FusionNetConfig, vb: VarBuilder) -> Result<Self> {
        let p = &cfg.pfs;
        let c = p.channels;
        // Depthwise biases are dropped: BN2 follows the merge.
        let dws = if p.shared_weights {
            vec![DepthwiseConv::new(c, p.kernel, false, vb.pp("dw"))?]
        } else {
            p.dilations
                .iter()
                .enumerate()
                .map(|(i, _)| DepthwiseConv::new(c, p.kernel, false, vb.pp(format!("dw{i}"))))
                .collect::<Result<Vec<_>>>()?
        };
        let merge_conv = match p.merge {
            PfsMerge::Concat => Some(Conv1x1::new(c * p.dilations.len(), c, false, vb.pp("merge"))?),
            PfsMerge::Sum | PfsMerge::Mean => None,
        };
        Ok(Self {
            pw1: Conv1x1::new(cin, c, false, vb.pp("pw1"))?,
            bn1: batch_norm(c, cfg.bn_eps, cfg.bn_momentum, vb.pp("bn1"))?,
            dws,
            dilations: p.dilations.clone(),
            merge: p.merge,
            merge_conv,
            bn2: batch_norm(c, cfg.bn_eps, cfg.bn_momentum, vb.pp("bn2"))?,
            pw2: Conv1x1::new(c, p.out_channels, true, vb.pp("pw2"))?,
            cin,
            residual: cfg.residual,
        })
    }

    /// x: (B, C_in, H, W). Returns (B, C_out, H, W).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        check_channels("PFS unit", x, self.cin)?;
        let h = self.bn1.forward_t(&self.pw1.forward(x)?, train)?;
        let forks = self
            .dilations
            .iter()
            .enumerate()
            .map(|(i, &dil)| self.dws[if self.dws.len() == 1 { 0 } else { i }].forward_dilated(&h, dil))
            .collect::<Result<Vec<_>>>()?;
        let merged = match self.merge {
            PfsMerge::Sum | PfsMerge::Mean => {
                let mut sum = forks[0].clone();
                for fork in &forks[1..] {
                    sum = (sum + fork)?;
                }
                if self.merge == PfsMerge::Mean { (sum / forks.len() as f64)? } else { sum }
            }
            PfsMerge::Concat => {
                let cat = Tensor::cat(&forks, 1)?;
                self.merge_conv.as_ref().expect("built for PfsMerge::Concat").forward(&cat)?
            }
        };
        let merged = if self.residual { (merged + h)? } else { merged };
        let merged = self.bn2.forward_t(&merged, train)?;
        tensor_ops::relu(&self.pw2.forward(&merged)?)
    }
}

impl Recomputable for PfsUnit {
    fn forward_train(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_t(x, true)
    }

    fn params(&self) -> Vec<Tensor> {
        let mut p = [self.pw1.params(), self.bn1.params()].concat();
        for dw in &self.dws {
            p.extend(dw.params());
        }
        if let Some(m) = &self.merge_conv {
            p.extend(m.params());
        }
        p.extend(self.bn2.params());
        p.extend(self.pw2.params());
        p
    }
}

/// The additive attention gate after convolution blocks I and II (mid fusion):
/// `alpha = sigmoid(psi(ReLU(W_r x_r + W_l x_l + b)) + b_psi)`, one value per position.
/// `W_r` has no bias and `W_l` carries `b` (Attention U-Net's form); `psi` maps to 1 channel
/// and carries `b_psi`.
#[derive(Debug, Clone)]
pub struct AttentionGate {
    w_r: Conv1x1,
    w_l: Conv1x1,
    psi: Conv1x1,
    channels: usize,
}

impl AttentionGate {
    /// Gates `channels`-wide features through `channels / reduction` intermediate channels.
    pub fn new(channels: usize, reduction: usize, vb: VarBuilder) -> Result<Self> {
        let inter = Self::inter_channels(channels, reduction);
        Ok(Self {
            w_r: Conv1x1::new(channels, inter, false, vb.pp("w_r"))?,
            w_l: Conv1x1::new(channels, inter, true, vb.pp("w_l"))?,
            psi: Conv1x1::new(inter, 1, true, vb.pp("psi"))?,
            channels,
        })
    }

    /// Intermediate width: `max(1, channels / reduction)`.
    pub fn inter_channels(channels: usize, reduction: usize) -> usize {
        (channels / reduction).max(1)
    }

    /// x_r, x_l: (B, C, H, W). Returns alpha: (B, 1, H, W), in (0, 1).
    pub fn alpha(&self, x_r: &Tensor, x_l: &Tensor) -> Result<Tensor> {
        assert_eq!(x_r.dims(), x_l.dims(), "attention gate: radar {:?} vs lidar {:?}", x_r.dims(), x_l.dims());
        check_channels("attention gate", x_r, self.channels)?;
        let q = tensor_ops::relu(&(self.w_r.forward(x_r)? + self.w_l.forward(x_l)?)?)?;
        candle_nn::ops::sigmoid(&self.psi.forward(&q)?)
    }

    /// x_r, x_l: (B, C, H, W). Returns the radar branch's next input `x_r + x_r * alpha`,
    /// (B, C, H, W).
    pub fn forward(&self, x_r: &Tensor, x_l: &Tensor) -> Result<Tensor> {
        let alpha = self.alpha(x_r, x_l)?;
        let x_hat = x_r.broadcast_mul(&alpha)?;
        x_r + x_hat
    }
}

/// One branch: input block, block I, block II, PFS, run in three stages so the attention gates
/// can sit between them.
#[derive(Debug, Clone)]
pub struct Branch {
    input: InputBlock,
    block1: Vec<Block1Unit>,
    block2: Vec<Block2Unit>,
    pfs: Vec<PfsUnit>,
    recompute: bool,
    /// With `recompute`: keep the 1x1 products for the recomputation (`!recompute_products`).
    keep_products: bool,
}

impl Branch {
    /// A branch taking `cin` input channels; weights under `vb`.
    pub fn new(cin: usize, cfg: &FusionNetConfig, vb: VarBuilder) -> Result<Self> {
        let input = InputBlock::new(cin, cfg, vb.pp("input"))?;
        let mut c = cfg.input_block.channels;
        let mut block1 = Vec::with_capacity(cfg.block1.depth);
        for i in 0..cfg.block1.depth {
            block1.push(Block1Unit::new(c, cfg, vb.pp("block1").pp(i))?);
            c = cfg.block1.channels;
        }
        let mut block2 = Vec::with_capacity(cfg.block2.depth);
        for i in 0..cfg.block2.depth {
            block2.push(Block2Unit::new(c, cfg, vb.pp("block2").pp(i))?);
            c = cfg.block2.channels;
        }
        let mut pfs = Vec::with_capacity(cfg.pfs.depth);
        for i in 0..cfg.pfs.depth {
            pfs.push(PfsUnit::new(c, cfg, vb.pp("pfs").pp(i))?);
            c = cfg.pfs.out_channels;
        }
        Ok(Self { input, block1, block2, pfs, recompute: cfg.recompute, keep_products: !cfg.recompute_products })
    }

    /// x: (B, C_in, H, W), normalised. Returns block I's output (B, C1, H/s, W/s).
    pub fn stage1(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let mut x = self.input.forward_t(x, train)?;
        for unit in &self.block1 {
            x = unit.forward_t(&x, train)?;
        }
        Ok(x)
    }

    /// x: (B, C1, h, w). Returns block II's output (B, C2, h, w).
    pub fn stage2(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let mut x = x.clone();
        for unit in &self.block2 {
            x = if train && self.recompute {
                checkpoint(unit, &x, self.keep_products)?
            } else {
                unit.forward_t(&x, train)?
            };
        }
        Ok(x)
    }

    /// x: (B, C2, h, w). Returns the PFS output (B, C_pfs, h, w).
    pub fn stage3(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let mut x = x.clone();
        for unit in &self.pfs {
            x = if train && self.recompute {
                checkpoint(unit, &x, self.keep_products)?
            } else {
                unit.forward_t(&x, train)?
            };
        }
        Ok(x)
    }

    /// x: (B, C_in, H, W). Returns (B, C_pfs, H/s, W/s).
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let x = self.stage1(x, train)?;
        let x = self.stage2(&x, train)?;
        self.stage3(&x, train)
    }
}

/// The two-branch fusion backbone (Table I; fusion modes of Tables III and IV).
#[derive(Debug, Clone)]
pub struct FusionNet {
    cfg: FusionNetConfig,
    /// The radar branch (`radar`), or the early-fusion branch (`early`).
    main: Branch,
    /// The Lidar branch (`lidar`), for late and mid fusion.
    lidar: Option<Branch>,
    /// The gates after blocks I and II (`attention1`, `attention2`), for mid fusion.
    gates: Option<(AttentionGate, AttentionGate)>,
    /// The 1x1 convolution feeding the detection head (`fusion`).
    fusion: Conv1x1,
}

impl FusionNet {
    /// Builds the network for `cfg` (validated first) with weights from `vb`.
    pub fn new(cfg: &FusionNetConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate("fusion-net config").map_err(candle_core::Error::wrap)?;
        let radar_c = cfg.input.radar_channels;
        let bev_c = cfg.input.bev_channels;
        let main = match cfg.fusion {
            Fusion::Early => Branch::new(radar_c + bev_c, cfg, vb.pp("early"))?,
            Fusion::LidarOnly => Branch::new(bev_c, cfg, vb.pp("lidar"))?,
            _ => Branch::new(radar_c, cfg, vb.pp("radar"))?,
        };
        let lidar = match cfg.fusion {
            Fusion::Late | Fusion::Mid => Some(Branch::new(bev_c, cfg, vb.pp("lidar"))?),
            Fusion::RadarOnly | Fusion::Early | Fusion::LidarOnly => None,
        };
        let gates = match cfg.fusion {
            Fusion::Mid => Some((
                AttentionGate::new(cfg.block1.channels, cfg.attention.reduction, vb.pp("attention1"))?,
                AttentionGate::new(cfg.block2.channels, cfg.attention.reduction, vb.pp("attention2"))?,
            )),
            _ => None,
        };
        let n_branches = if lidar.is_some() { 2 } else { 1 };
        let fusion = Conv1x1::new(n_branches * cfg.pfs.out_channels, cfg.out_channels, true, vb.pp("fusion"))?;
        Ok(Self { cfg: cfg.clone(), main, lidar, gates, fusion })
    }

    /// The configuration the network was built from.
    pub fn config(&self) -> &FusionNetConfig {
        &self.cfg
    }

    /// Channels of the output feature map (`out_channels`).
    pub fn out_channels(&self) -> usize {
        self.cfg.out_channels
    }

    /// Output stride in pixels (16 for the paper).
    pub fn stride(&self) -> usize {
        self.cfg.stride()
    }

    /// Configured input (height, width).
    pub fn input_size(&self) -> (usize, usize) {
        self.cfg.input_size()
    }

    /// radar: (B, 3, H, W) or (B, 1, H, W) (the grey image, replicated to 3 channels here), raw
    /// 0-255 values as u8 or f32. bev: (B, 3, H, W) occupancy/height/intensity on the same grid,
    /// raw 0-255; required for early, late, mid fusion and Lidar only, ignored for radar only
    /// (Lidar only reads the radar input's shape alone). H and W
    /// satisfy `(H - k) % s == 0` for the input block (multiples of 16 for the paper). Returns
    /// (B, out_channels, H/16, W/16). Input mistakes are errors; `train` selects BatchNorm's
    /// batch statistics (and updates the running ones).
    pub fn forward_t(&self, radar: &Tensor, bev: Option<&Tensor>, train: bool) -> Result<Tensor> {
        let radar = self.prepare("radar", radar, true)?;
        let bev = match (self.cfg.fusion, bev) {
            (Fusion::RadarOnly, _) => None,
            (_, None) => candle_core::bail!("fusion mode {:?} needs a Lidar BEV input, got none", self.cfg.fusion),
            (_, Some(bev)) => {
                let bev = self.prepare("bev", bev, false)?;
                if bev.dims() != radar.dims() {
                    candle_core::bail!("bev {:?} must have the radar input's shape {:?}", bev.dims(), radar.dims());
                }
                Some(bev)
            }
        };
        let (b, _, h, w) = radar.dims4()?;
        let features = match (self.cfg.fusion, &self.lidar, &self.gates) {
            (Fusion::RadarOnly, _, _) => self.main.forward_t(&radar, train)?,
            (Fusion::LidarOnly, _, _) => self.main.forward_t(bev.as_ref().expect("checked above"), train)?,
            (Fusion::Early, _, _) => {
                let stacked = Tensor::cat(&[&radar, bev.as_ref().expect("checked above")], 1)?;
                self.main.forward_t(&stacked, train)?
            }
            (Fusion::Late, Some(lidar), _) => {
                let r = self.main.forward_t(&radar, train)?;
                let l = lidar.forward_t(bev.as_ref().expect("checked above"), train)?;
                Tensor::cat(&[r, l], 1)?
            }
            (Fusion::Mid, Some(lidar), Some((gate1, gate2))) => {
                let bev = bev.as_ref().expect("checked above");
                let r = self.main.stage1(&radar, train)?;
                let l = lidar.stage1(bev, train)?;
                let r = gate1.forward(&r, &l)?;
                let r = self.main.stage2(&r, train)?;
                let l = lidar.stage2(&l, train)?;
                let r = gate2.forward(&r, &l)?;
                let r = self.main.stage3(&r, train)?;
                let l = lidar.stage3(&l, train)?;
                Tensor::cat(&[r, l], 1)?
            }
            (fusion, _, _) => unreachable!("FusionNet::new builds the branches for {fusion:?}"),
        };
        let out = self.fusion.forward(&features)?;
        let (k, s) = (self.cfg.input_block.kernel, self.cfg.input_block.stride);
        let expected = [b, self.cfg.out_channels, (h - k) / s + 1, (w - k) / s + 1];
        assert_eq!(out.dims(), expected, "fusion-net output {:?}, expected {expected:?}", out.dims());
        Ok(out)
    }

    /// The attention gates' values for mid fusion, in inference mode: `alpha` after block I and
    /// after block II, each (B, 1, H/16, W/16) in (0, 1), cell (i, j) covering input pixels
    /// `[16 j, 16 j + 16) x [16 i, 16 i + 16)`. `None` for the other fusion modes, which have no
    /// gates. Inputs as for [`FusionNet::forward_t`].
    pub fn gate_maps(&self, radar: &Tensor, bev: &Tensor) -> Result<Option<(Tensor, Tensor)>> {
        let (Some(lidar), Some((gate1, gate2))) = (&self.lidar, &self.gates) else { return Ok(None) };
        let radar = self.prepare("radar", radar, true)?;
        let bev = self.prepare("bev", bev, false)?;
        let r = self.main.stage1(&radar, false)?;
        let l = lidar.stage1(&bev, false)?;
        let alpha1 = gate1.alpha(&r, &l)?;
        let r = gate1.forward(&r, &l)?;
        let r = self.main.stage2(&r, false)?;
        let l = lidar.stage2(&l, false)?;
        let alpha2 = gate2.alpha(&r, &l)?;
        Ok(Some((alpha1, alpha2)))
    }

    /// Checks a user input (B, C, H, W), converts it to f32 and normalises it.
    fn prepare(&self, what: &str, x: &Tensor, is_radar: bool) -> Result<Tensor> {
        let dims = x.dims();
        if dims.len() != 4 {
            candle_core::bail!("{what} input must be (B, C, H, W), got {dims:?}");
        }
        let (b, c, h, w) = (dims[0], dims[1], dims[2], dims[3]);
        let expected_c = if is_radar { self.cfg.input.radar_channels } else { self.cfg.input.bev_channels };
        let x = if c == expected_c {
            x.clone()
        } else if is_radar && c == 1 {
            x.broadcast_as((b, expected_c, h, w))?
        } else {
            candle_core::bail!("{what} input {dims:?} has {c} channels, expected {expected_c}");
        };
        let (k, s) = (self.cfg.input_block.kernel, self.cfg.input_block.stride);
        if b == 0 || h < k || w < k || (h - k) % s != 0 || (w - k) % s != 0 {
            candle_core::bail!(
                "{what} input {dims:?}: need B >= 1 and H, W >= {k} with (H - {k}) and (W - {k}) multiples of {s}"
            );
        }
        let n = &self.cfg.input.normalization;
        let (mean, std) = if is_radar { (n.radar_mean, n.radar_std) } else { (n.bev_mean, n.bev_std) };
        let device = x.device();
        let mean = Tensor::from_slice(&mean, (1, 3, 1, 1), device)?;
        let inv_std = Tensor::from_slice(&std.map(|s| 1.0 / s), (1, 3, 1, 1), device)?;
        let x = (x.to_dtype(DType::F32)?.detach() * n.scale as f64)?;
        x.broadcast_sub(&mean)?.broadcast_mul(&inv_std)
    }
}

/// The variables an optimiser should train: every variable of `varmap` except BatchNorm running
/// statistics (`running_mean`, `running_var`), which BatchNorm updates itself.
pub fn trainable_vars(varmap: &VarMap) -> Vec<Var> {
    let data = varmap.data().lock().expect("VarMap lock poisoned");
    let mut named: Vec<(&String, &Var)> =
        data.iter().filter(|(name, _)| !(name.ends_with(".running_mean") || name.ends_with(".running_var"))).collect();
    named.sort_by(|a, b| a.0.cmp(b.0));
    named.into_iter().map(|(_, var)| var.clone()).collect()
}
