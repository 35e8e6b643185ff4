//! BatchNorm over the channels of `(B, C, H, W)` maps as one fused CPU custom op per pass.
//!
//! candle-nn's `BatchNorm::forward_train` is a chain of element-wise ops (a transposed copy, the
//! mean, a subtraction, a square, a division, a multiplication, an addition, a copy back), each
//! a full-size tensor that the autograd graph keeps until backward, each run on one thread
//! (radfuse runs Candle's element-wise pool single-threaded, crates/cli/src/main.rs). For the
//! `paper` network that is about 7 copies of every normalised map: most of a training step's
//! memory. [`BatchNorm2d`] computes the same result in one parallel pass over the input after
//! one pass for the statistics, keeps only its input for backward, and computes the three
//! gradients in two more passes:
//!
//! `x_hat = (x - mean) / sqrt(var + eps)`, `y = weight * x_hat + bias`, with `mean` and the
//! biased `var` over `(B, H, W)` per channel (training) or the running statistics (inference);
//! backward (training): `d_bias = sum(dy)`, `d_weight = sum(dy * x_hat)`,
//! `dx = weight / sqrt(var + eps) * (dy - d_bias / N - x_hat * d_weight / N)`, `N = B H W`
//! (Ioffe and Szegedy 2015, §3). Running statistics follow candle-nn (and PyTorch):
//! `running = (1 - momentum) running + momentum * batch`, the variance unbiased by `N / (N - 1)`.
//!
//! Weights live under candle-nn's names (`weight`, `bias`, `running_mean`, `running_var`), so
//! checkpoints are unchanged. On other devices or dtypes the layer is candle-nn's BatchNorm, and
//! [`with_reference_layers`] selects candle-nn's layer on the CPU too (for equivalence tests).

use std::cell::Cell;
use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Module, Result, Shape, Tensor, Var};
use candle_nn::{BatchNorm, BatchNormConfig, VarBuilder};
use rayon::prelude::*;

thread_local! {
    /// Set inside [`with_reference_layers`].
    static REFERENCE: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with every [`BatchNorm2d`] on this thread taking candle-nn's layer (its chain of
/// element-wise ops) instead of the fused ops: the reference the fused path is checked against,
/// for example a whole detector's detections with and without the fusion. Results agree to
/// float tolerance.
pub fn with_reference_layers<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            REFERENCE.with(|r| r.set(self.0));
        }
    }
    let _restore = Restore(REFERENCE.with(|r| r.replace(true)));
    f()
}

/// BatchNorm over `channels` with affine weight and bias (fused CPU custom op; candle-nn's
/// BatchNorm elsewhere).
#[derive(Debug, Clone)]
pub struct BatchNorm2d {
    inner: BatchNorm,
    running_mean: Var,
    running_var: Var,
    weight: Tensor,
    bias: Tensor,
    eps: f64,
    momentum: f64,
}

impl BatchNorm2d {
    /// The layer's variables under `vb` (candle-nn's names and initial values).
    pub fn new(channels: usize, eps: f64, momentum: f64, vb: VarBuilder) -> Result<Self> {
        let cfg = BatchNormConfig { eps, remove_mean: true, affine: true, momentum };
        let inner = candle_nn::batch_norm(channels, cfg, vb)?;
        let (weight, bias) = inner.weight_and_bias().expect("affine batch norm");
        let (weight, bias) = (weight.clone(), bias.clone());
        let running_mean = Var::from_tensor(inner.running_mean())?;
        let running_var = Var::from_tensor(inner.running_var())?;
        Ok(Self { inner, running_mean, running_var, weight, bias, eps, momentum })
    }

    /// The trainable tensors: weight, bias.
    pub fn params(&self) -> Vec<Tensor> {
        vec![self.weight.clone(), self.bias.clone()]
    }

    /// x: (B, C, H, W). Returns (B, C, H, W). `train`: batch statistics, and the running ones
    /// updated (not while [`crate::recompute::recomputing`]); otherwise the running statistics.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !x.device().is_cpu() || x.dtype() != DType::F32 || x.rank() != 4 || REFERENCE.with(Cell::get) {
            return candle_core::ModuleT::forward_t(&self.inner, x, train);
        }
        let x = x.contiguous()?;
        if !train {
            // Inference: one per-channel scale and shift (C values) applied in one pass.
            let inv_std = (self.running_var.as_tensor() + self.eps)?.sqrt()?.recip()?;
            let scale = (&self.weight * inv_std)?;
            let shift = (&self.bias - (self.running_mean.as_tensor() * &scale)?)?;
            return x.apply_op3(&scale, &shift, ChannelAffine);
        }
        let stats = Arc::new(Mutex::new(None));
        let y = x.apply_op3(&self.weight, &self.bias, BatchNormTrain { eps: self.eps, stats: stats.clone() })?;
        if crate::recompute::recomputing() {
            return Ok(y);
        }
        let (mean, var, n) = stats.lock().expect("batch norm stats lock").clone().expect("set by cpu_fwd");
        let c = mean.len();
        let device = x.device();
        let mean = Tensor::from_vec(mean, c, device)?;
        let unbiased = if n > 1 { n as f64 / (n - 1) as f64 } else { 1.0 };
        let var = (Tensor::from_vec(var, c, device)? * unbiased)?;
        let m = self.momentum;
        self.running_mean.set(&((self.running_mean.as_tensor() * (1.0 - m))? + (mean * m)?)?)?;
        self.running_var.set(&((self.running_var.as_tensor() * (1.0 - m))? + (var * m)?)?)?;
        Ok(y)
    }
}

impl Module for BatchNorm2d {
    /// Inference mode.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_t(x, false)
    }
}

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    tensor_ops::f32_slice("batch norm", s, l, what)
}

/// The host data of a contiguous f32 tensor.
fn host_vec(t: &Tensor) -> Result<Vec<f32>> {
    t.contiguous()?.flatten_all()?.to_vec1::<f32>()
}

/// Per-channel sums over the `B` planes of each channel of a `(B, C, plane)` map:
/// `f(channel, plane index b * C + channel) -> (a, b)`, summed in f64.
fn channel_sums(b: usize, c: usize, f: impl Fn(usize, usize) -> (f64, f64) + Sync) -> Vec<(f64, f64)> {
    (0..c)
        .into_par_iter()
        .map(|ch| {
            let mut acc = (0f64, 0f64);
            for bi in 0..b {
                let (s, t) = f(ch, bi * c + ch);
                acc.0 += s;
                acc.1 += t;
            }
            acc
        })
        .collect()
}

/// Sum of a slice in f32 lanes of 8 (vectorisable), returned in f64.
fn sum8(v: &[f32]) -> f64 {
    let mut lanes = [0f32; 8];
    let chunks = v.chunks_exact(8);
    let rest = chunks.remainder();
    for ch in chunks {
        for k in 0..8 {
            lanes[k] += ch[k];
        }
    }
    lanes.iter().map(|&l| f64::from(l)).sum::<f64>() + rest.iter().map(|&r| f64::from(r)).sum::<f64>()
}

/// `sum(a * b)` in f32 lanes of 8, returned in f64.
fn dot8(a: &[f32], b: &[f32]) -> f64 {
    let mut lanes = [0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let rest: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(&x, &y)| f64::from(x * y)).sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            lanes[k] += x[k] * y[k];
        }
    }
    lanes.iter().map(|&l| f64::from(l)).sum::<f64>() + rest
}

/// Mean and biased variance per channel of `x` `(B, C, plane)` (two passes, f64 sums).
fn mean_var(x: &[f32], b: usize, c: usize, plane: usize) -> (Vec<f32>, Vec<f32>) {
    let n = (b * plane) as f64;
    let sums = channel_sums(b, c, |_, p| (sum8(&x[p * plane..(p + 1) * plane]), 0.0));
    let mean: Vec<f32> = sums.iter().map(|s| (s.0 / n) as f32).collect();
    let sq = channel_sums(b, c, |ch, p| {
        let m = mean[ch];
        let v = &x[p * plane..(p + 1) * plane];
        let mut lanes = [0f32; 8];
        let chunks = v.chunks_exact(8);
        let rest: f64 = chunks.remainder().iter().map(|&r| f64::from((r - m) * (r - m))).sum();
        for ch8 in chunks {
            for k in 0..8 {
                let d = ch8[k] - m;
                lanes[k] += d * d;
            }
        }
        (lanes.iter().map(|&l| f64::from(l)).sum::<f64>() + rest, 0.0)
    });
    let var = sq.iter().map(|s| (s.0 / n) as f32).collect();
    (mean, var)
}

/// `out[b, c, :] = x[b, c, :] * scale[c] + shift[c]`, in parallel over planes.
fn affine(x: &[f32], c: usize, plane: usize, scale: &[f32], shift: &[f32]) -> Vec<f32> {
    let mut out = vec![0f32; x.len()];
    out.par_chunks_mut(plane).zip(x.par_chunks(plane)).enumerate().for_each(|(p, (o, xi))| {
        let (s, t) = (scale[p % c], shift[p % c]);
        for (o, &v) in o.iter_mut().zip(xi) {
            *o = v * s + t;
        }
    });
    out
}

/// Batch statistics shared between the forward op, its backward and the layer: per-channel
/// mean, biased variance, and the count `N = B H W`.
type SharedStats = Arc<Mutex<Option<(Vec<f32>, Vec<f32>, usize)>>>;

/// Training-mode BatchNorm: `(x, weight, bias) -> y` with batch statistics, which it hands to
/// the layer through `stats` (mean, biased variance, N) for the running averages and keeps for
/// its backward.
struct BatchNormTrain {
    eps: f64,
    stats: SharedStats,
}

impl CustomOp3 for BatchNormTrain {
    fn name(&self) -> &'static str {
        "batch-norm-train"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, "input")?;
        let weight = f32_slice(s2, l2, "weight")?;
        let bias = f32_slice(s3, l3, "bias")?;
        let (b, c, h, w) = l1.shape().dims4()?;
        if weight.len() != c || bias.len() != c {
            candle_core::bail!("batch norm: {c} channels but weight {} and bias {}", weight.len(), bias.len());
        }
        let plane = h * w;
        let (mean, var) = mean_var(x, b, c, plane);
        let scale: Vec<f32> = (0..c).map(|k| weight[k] / (f64::from(var[k]) + self.eps).sqrt() as f32).collect();
        let shift: Vec<f32> = (0..c).map(|k| bias[k] - mean[k] * scale[k]).collect();
        let out = affine(x, c, plane, &scale, &shift);
        *self.stats.lock().expect("batch norm stats lock") = Some((mean, var, b * plane));
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (b, c, h, w) = x.dims4()?;
        let plane = h * w;
        let n = (b * plane) as f64;
        let (mean, var) = match self.stats.lock().expect("batch norm stats lock").clone() {
            Some((mean, var, _)) => (mean, var),
            None => candle_core::bail!("batch norm backward before forward"),
        };
        let xs = host_vec(x)?;
        let dy = host_vec(grad_res)?;
        let wv = host_vec(weight)?;
        let inv_std: Vec<f32> = var.iter().map(|&v| (1.0 / (f64::from(v) + self.eps).sqrt()) as f32).collect();
        // d_bias = sum(dy); d_weight = sum(dy * x_hat) = inv_std * (sum(dy * x) - mean sum(dy)).
        let sums = channel_sums(b, c, |_, p| {
            let (d, xv) = (&dy[p * plane..(p + 1) * plane], &xs[p * plane..(p + 1) * plane]);
            (sum8(d), dot8(d, xv))
        });
        let d_bias: Vec<f32> = sums.iter().map(|s| s.0 as f32).collect();
        let d_weight: Vec<f32> = sums
            .iter()
            .enumerate()
            .map(|(k, s)| ((s.1 - f64::from(mean[k]) * s.0) * f64::from(inv_std[k])) as f32)
            .collect();
        // dx = a * dy + bx * x + cx per channel, with a = w inv_std,
        // x_hat = (x - mean) inv_std, dx = a (dy - d_bias/N - x_hat d_weight/N).
        let mut dx = vec![0f32; xs.len()];
        dx.par_chunks_mut(plane).enumerate().for_each(|(p, out)| {
            let k = p % c;
            let a = wv[k] * inv_std[k];
            let g = (f64::from(d_weight[k]) / n) as f32 * inv_std[k];
            let off = (f64::from(d_bias[k]) / n) as f32;
            let m = mean[k];
            let (d, xv) = (&dy[p * plane..(p + 1) * plane], &xs[p * plane..(p + 1) * plane]);
            for ((o, &dyv), &xval) in out.iter_mut().zip(d).zip(xv) {
                *o = a * (dyv - off - (xval - m) * g);
            }
        });
        let device = x.device();
        Ok((
            Some(Tensor::from_vec(dx, (b, c, h, w), device)?),
            Some(Tensor::from_vec(d_weight, c, device)?),
            Some(Tensor::from_vec(d_bias, c, device)?),
        ))
    }
}

/// `(x, scale, shift) -> x * scale[c] + shift[c]` over the channels of `(B, C, H, W)`.
struct ChannelAffine;

impl CustomOp3 for ChannelAffine {
    fn name(&self) -> &'static str {
        "channel-affine"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, "input")?;
        let scale = f32_slice(s2, l2, "scale")?;
        let shift = f32_slice(s3, l3, "shift")?;
        let (_, c, h, w) = l1.shape().dims4()?;
        if scale.len() != c || shift.len() != c {
            candle_core::bail!("channel affine: {c} channels but scale {} and shift {}", scale.len(), shift.len());
        }
        Ok((CpuStorage::F32(affine(x, c, h * w, scale, shift)), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        scale: &Tensor,
        _shift: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let c = scale.dim(0)?;
        let dx = grad_res.broadcast_mul(&scale.reshape((1, c, 1, 1))?)?;
        let d_scale = (grad_res * x)?.sum_keepdim(0)?.sum_keepdim(2)?.sum_keepdim(3)?.flatten_all()?;
        let d_shift = grad_res.sum_keepdim(0)?.sum_keepdim(2)?.sum_keepdim(3)?.flatten_all()?;
        Ok((Some(dx), Some(d_scale), Some(d_shift)))
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, ModuleT};
    use candle_nn::VarMap;

    use super::*;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    /// The fused layer against candle-nn's BatchNorm on the same variables: outputs, the three
    /// gradients and the running statistics, in training and in inference mode.
    #[test]
    fn matches_candle_nn_batch_norm() {
        let dev = Device::Cpu;
        for (b, c, h, w) in [(2, 5, 7, 9), (1, 3, 4, 4), (3, 16, 5, 3)] {
            let map = VarMap::new();
            let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
            let fused = BatchNorm2d::new(c, 1e-5, 0.1, vb.clone()).unwrap();
            let weight = Tensor::randn(1f32, 0.3, c, &dev).unwrap();
            let bias = Tensor::randn(0f32, 0.5, c, &dev).unwrap();
            for (name, v) in map.data().lock().unwrap().iter() {
                match name.as_str() {
                    "weight" => v.set(&weight).unwrap(),
                    "bias" => v.set(&bias).unwrap(),
                    _ => {}
                }
            }
            // candle-nn's layer on its own running statistics and the same weight and bias.
            let rm = Var::new(&[0f32; 16][..c], &dev).unwrap();
            let rv = Var::new(&[1f32; 16][..c], &dev).unwrap();
            let (wv, bv) = (Var::from_tensor(&weight).unwrap(), Var::from_tensor(&bias).unwrap());
            let reference = BatchNorm::new_with_momentum(
                c,
                rm.as_tensor().clone(),
                rv.as_tensor().clone(),
                wv.as_tensor().clone(),
                bv.as_tensor().clone(),
                1e-5,
                0.1,
            )
            .unwrap();
            let x = Var::from_tensor(&(Tensor::randn(0.5f32, 2.0, (b, c, h, w), &dev).unwrap())).unwrap();
            let dy = Tensor::randn(0f32, 1.0, (b, c, h, w), &dev).unwrap();
            for train in [true, false] {
                let y1 = fused.forward_t(x.as_tensor(), train).unwrap();
                let y2 = reference.forward_t(x.as_tensor(), train).unwrap();
                assert!(max_diff(&y1, &y2) < 1e-4, "output, train {train}: {}", max_diff(&y1, &y2));
                let g1 = (&y1 * &dy).unwrap().sum_all().unwrap().backward().unwrap();
                let g2 = (&y2 * &dy).unwrap().sum_all().unwrap().backward().unwrap();
                for (what, a, bt) in [
                    ("x", x.as_tensor(), x.as_tensor()),
                    ("weight", &fused.weight, wv.as_tensor()),
                    ("bias", &fused.bias, bv.as_tensor()),
                ] {
                    let (ga, gb) = (g1.get(a).unwrap(), g2.get(bt).unwrap());
                    assert!(max_diff(ga, gb) < 1e-3, "d{what}, train {train}: {}", max_diff(ga, gb));
                }
                let rm_diff = max_diff(fused.running_mean.as_tensor(), reference.running_mean());
                let rv_diff = max_diff(fused.running_var.as_tensor(), reference.running_var());
                assert!(rm_diff < 1e-5 && rv_diff < 1e-5, "running stats: {rm_diff} {rv_diff}");
            }
        }
    }
}
