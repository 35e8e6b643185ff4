//! The backbone's primitive layers: 1x1 convolution as a matmul, the patch-embedding convolution
//! as reshape + matmul, the depthwise convolution layer, and BatchNorm construction.
//!
//! Weights are stored in candle's conv2d layout (`(C_out, C_in, KH, KW)`, names `weight` and
//! `bias`), so a checkpoint is independent of which kernel computes the layer.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::batch_norm::BatchNorm2d;

use crate::depthwise::{DepthwiseGeometry, depthwise_conv2d};

/// 1x1 convolution of `x` (B, C_in, H, W) with `weight` (C_out, C_in, 1, 1) and an optional
/// `bias` (C_out), written as a batched matmul `(C_out, C_in) x (B, C_in, H*W)`. Returns
/// (B, C_out, H, W). Candle's conv2d backward is a scalar transposed convolution on CPU; the
/// matmul's backward is two more matmuls (docs/BENCHMARKS.md, `conv1x1_fwd_bwd`). The product
/// and the bias are `tensor_ops`' ops, whose backward sums the weight and bias gradients over
/// contiguous memory (Candle's broadcast forms sum them with a strided reduction). Inside a
/// recomputed unit the product is kept in the first forward and replayed in the recomputation
/// (`crate::recompute`).
pub fn conv1x1_matmul(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    let (b, cin, h, w) = x.dims4()?;
    let (cout, wcin, one_h, one_w) = weight.dims4()?;
    assert!(
        wcin == cin && one_h == 1 && one_w == 1,
        "conv1x1: weight {:?} does not fit input {:?}",
        weight.dims(),
        x.dims()
    );
    let w2 = weight.reshape((cout, cin))?;
    let x3 = x.reshape((b, cin, h * w))?;
    let out = match crate::recompute::kept_product()? {
        // A recomputation replays the product its unit's first forward kept.
        Some(product) => tensor_ops::replayed_matmul(&w2, &x3, &product)?,
        None => {
            let out = if b == 1 {
                w2.matmul(&x3.squeeze(0)?)?.unsqueeze(0)?
            } else {
                tensor_ops::shared_weight_matmul(&w2, &x3)?
            };
            crate::recompute::keep_product(&out);
            out
        }
    };
    let out = out.reshape((b, cout, h, w))?;
    match bias {
        Some(bias) => tensor_ops::add_bias(&out, bias, 1),
        None => Ok(out),
    }
}

/// A 1x1 convolution layer (weights `(C_out, C_in, 1, 1)`), computed by [`conv1x1_matmul`].
#[derive(Debug, Clone)]
pub struct Conv1x1 {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Conv1x1 {
    /// Kaiming-uniform weights as candle's conv2d; bias only when `bias` is true.
    pub fn new(cin: usize, cout: usize, bias: bool, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints((cout, cin, 1, 1), "weight", candle_nn::init::DEFAULT_KAIMING_NORMAL)?;
        let bias = if bias {
            let bound = 1.0 / (cin as f64).sqrt();
            Some(vb.get_with_hints(cout, "bias", Init::Uniform { lo: -bound, up: bound })?)
        } else {
            None
        };
        Ok(Self { weight, bias })
    }

    /// The trainable tensors: weight, then bias when present.
    pub fn params(&self) -> Vec<Tensor> {
        std::iter::once(self.weight.clone()).chain(self.bias.clone()).collect()
    }

    /// Parameter count: `cin*cout` (+ `cout` with a bias).
    pub fn n_params(cin: usize, cout: usize, bias: bool) -> usize {
        cin * cout + if bias { cout } else { 0 }
    }
}

impl Module for Conv1x1 {
    /// x: (B, C_in, H, W). Returns (B, C_out, H, W).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        conv1x1_matmul(x, &self.weight, self.bias.as_ref())
    }
}

/// The input block's convolution (Eq. 1): a `k x k` convolution with stride `s`. When `k == s`
/// (the paper: 16 and 16) the patches do not overlap and it runs as reshape + matmul; otherwise
/// it is candle's conv2d (no padding).
#[derive(Debug, Clone)]
pub struct PatchConv {
    weight: Tensor,
    bias: Tensor,
    kernel: usize,
    stride: usize,
}

impl PatchConv {
    /// Weights `(C_out, C_in, k, k)` and bias `(C_out)`.
    pub fn new(cin: usize, cout: usize, kernel: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        let weight =
            vb.get_with_hints((cout, cin, kernel, kernel), "weight", candle_nn::init::DEFAULT_KAIMING_NORMAL)?;
        let bound = 1.0 / ((cin * kernel * kernel) as f64).sqrt();
        let bias = vb.get_with_hints(cout, "bias", Init::Uniform { lo: -bound, up: bound })?;
        Ok(Self { weight, bias, kernel, stride })
    }
}

impl Module for PatchConv {
    /// x: (B, C_in, H, W); with `k == s`, H and W multiples of s. Returns
    /// (B, C_out, (H-k)/s + 1, (W-k)/s + 1).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, cin, h, w) = x.dims4()?;
        let (cout, wcin, _, _) = self.weight.dims4()?;
        assert_eq!(wcin, cin, "patch conv: weight {:?} does not fit input {:?}", self.weight.dims(), x.dims());
        let (k, s) = (self.kernel, self.stride);
        if k == s {
            assert!(h % k == 0 && w % k == 0, "patch conv: input {:?} is not a multiple of the patch {k}", x.dims());
            let (hp, wp) = (h / k, w / k);
            let patches = x
                .reshape((b, cin, hp, k, wp, k))?
                .permute((0, 2, 4, 1, 3, 5))?
                .contiguous()?
                .reshape((b * hp * wp, cin * k * k))?;
            let w2 = self.weight.reshape((cout, cin * k * k))?;
            tensor_ops::add_bias(&patches.matmul(&w2.t()?)?, &self.bias, 1)?
                .reshape((b, hp, wp, cout))?
                .permute((0, 3, 1, 2))?
                .contiguous()
        } else {
            tensor_ops::add_bias(&x.conv2d(&self.weight, 0, s, 1, 1)?, &self.bias, 1)
        }
    }
}

/// A depthwise `k x k` convolution (weights `(C, 1, k, k)`, optional bias `(C)`) with "same"
/// padding, computed by [`depthwise_conv2d`] (custom op on CPU, candle's conv2d elsewhere). The
/// dilation is given per call so the PFS can share one weight across dilations.
#[derive(Debug, Clone)]
pub struct DepthwiseConv {
    weight: Tensor,
    bias: Option<Tensor>,
    kernel: usize,
}

impl DepthwiseConv {
    /// Weights `(C, 1, k, k)`, bias `(C)` when `bias` is true.
    pub fn new(channels: usize, kernel: usize, bias: bool, vb: VarBuilder) -> Result<Self> {
        let weight =
            vb.get_with_hints((channels, 1, kernel, kernel), "weight", candle_nn::init::DEFAULT_KAIMING_NORMAL)?;
        let bias = if bias {
            let bound = 1.0 / (kernel as f64);
            Some(vb.get_with_hints(channels, "bias", Init::Uniform { lo: -bound, up: bound })?)
        } else {
            None
        };
        Ok(Self { weight, bias, kernel })
    }

    /// The trainable tensors: weight, then bias when present.
    pub fn params(&self) -> Vec<Tensor> {
        std::iter::once(self.weight.clone()).chain(self.bias.clone()).collect()
    }

    /// x: (B, C, H, W). Returns (B, C, H, W) ("same" padding at `dilation`).
    pub fn forward_dilated(&self, x: &Tensor, dilation: usize) -> Result<Tensor> {
        let geom = DepthwiseGeometry::same(self.kernel, self.kernel, dilation);
        let out = depthwise_conv2d(x, &self.weight, geom)?;
        match &self.bias {
            Some(bias) => tensor_ops::add_bias(&out, bias, 1),
            None => Ok(out),
        }
    }
}

/// BatchNorm over `channels` ([`BatchNorm2d`]: affine weight and bias trained; `running_mean`
/// and `running_var` live in the same VarMap, so checkpoints carry them).
pub fn batch_norm(channels: usize, eps: f64, momentum: f64, vb: VarBuilder) -> Result<BatchNorm2d> {
    BatchNorm2d::new(channels, eps, momentum, vb)
}
