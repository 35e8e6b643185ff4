//! Candle custom ops that the backbone (fusion-net) and the detection head (rpn-obb) share: a
//! bias added along one dimension, a weight shared by every batch element times a batch of
//! matrices (the 1x1 convolution) and ReLU, each with a backward that Candle's graph form makes
//! slow; and that product replayed from a kept value ([`replayed_matmul`], for activation
//! recomputation).
//!
//! Candle 0.11's graph form of `x.broadcast_add(bias)` keeps a full-size broadcast copy node,
//! and its backward sums the gradient over the broadcast dimensions with a generic strided
//! reduction that spends several integer divisions on every element: for the `tiny` training
//! step (biases on `(2, C, 24, 24)` maps and `(1152, C)` rows) that was a tenth of the step's
//! time, about as much as the backbone's whole forward (docs/BENCHMARKS.md, session 27).
//! `w.broadcast_matmul(x)` copies the weight once per batch element and sums its gradient the
//! same way. [`add_bias`] and [`shared_weight_matmul`] compute the same values without the
//! broadcast copies, give the input gradient as the upstream gradient itself (no copy) and sum
//! the bias and weight gradients over contiguous memory.
//!
//! On other devices or dtypes both fall back to Candle's graph form (same values). [`f32_slice`]
//! is the CPU-storage accessor every custom op of the model crates reads its operands with.
//!
//! ```
//! use candle_core::{Device, Tensor, Var};
//! # fn main() -> candle_core::Result<()> {
//! let dev = Device::Cpu;
//! let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, 8, 4, 4), &dev)?)?; // (B, C_in, H, W)
//! let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (16, 8), &dev)?)?; // (C_out, C_in)
//! let b = Var::zeros(16, candle_core::DType::F32, &dev)?;
//! // A 1x1 convolution with bias: (2, 16, 16) then (2, 16, 4, 4).
//! let y = tensor_ops::shared_weight_matmul(w.as_tensor(), &x.as_tensor().reshape((2, 8, 16))?)?;
//! let y = tensor_ops::add_bias(&y.reshape((2, 16, 4, 4))?, b.as_tensor(), 1)?;
//! let grads = y.sum_all()?.backward()?;
//! // d(sum)/d(bias) is the number of positions each channel's bias was added at: 2 x 4 x 4.
//! assert_eq!(grads.get(b.as_tensor()).unwrap().to_vec1::<f32>()?, vec![32.0; 16]);
//! # Ok(())
//! # }
//! ```

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Result, Shape, Storage, Tensor, bail};

/// `x + bias`, the bias broadcast along dimension `dim` of `x`: `bias` has `x.dim(dim)`
/// elements, e.g. `dim = 1` for a per-channel bias of `(B, C, H, W)` or a per-column bias of
/// `(R, C)`. Returns a tensor of `x`'s shape (contiguous). Gradients: `x` gets the upstream
/// gradient unchanged, `bias` its sum over every dimension but `dim` (f64 sums).
pub fn add_bias(x: &Tensor, bias: &Tensor, dim: usize) -> Result<Tensor> {
    let dims = x.dims();
    if dim >= dims.len() {
        bail!("add_bias: dimension {dim} of a rank-{} tensor {dims:?}", dims.len());
    }
    if bias.dims() != [dims[dim]] {
        bail!("add_bias: bias of shape {:?} for dimension {dim} of {dims:?} (expected [{}])", bias.dims(), dims[dim]);
    }
    if !(x.device().is_cpu() && x.dtype() == DType::F32 && bias.dtype() == DType::F32) {
        let mut shape = vec![1; dims.len()];
        shape[dim] = dims[dim];
        return x.broadcast_add(&bias.reshape(shape)?);
    }
    x.contiguous()?.apply_op2(&bias.contiguous()?, BiasAdd { dim })
}

/// `w x[b]` for every `b`: `w` `(M, K)` and `x` `(B, K, N)`. Returns `(B, M, N)` (contiguous).
/// One gemm per batch element reading the one weight (no per-batch copy of it); the weight's
/// gradient is `sum_b dy[b] x[b]^T`, summed as `(M, K)` products, the input's `w^T dy[b]`.
pub fn shared_weight_matmul(w: &Tensor, x: &Tensor) -> Result<Tensor> {
    let (_, k) = w.dims2()?;
    let (_, xk, _) = x.dims3()?;
    if xk != k {
        bail!("shared_weight_matmul: weight {:?} does not fit input {:?}", w.dims(), x.dims());
    }
    if !(x.device().is_cpu() && x.dtype() == DType::F32 && w.dtype() == DType::F32) {
        return w.broadcast_matmul(x);
    }
    x.contiguous()?.apply_op2(&w.contiguous()?, SharedWeightMatmul)
}

/// A product `w x[b]` already computed: `product` `(B, M, N)` holds [`shared_weight_matmul`]'s
/// value for `w` `(M, K)` and `x` `(B, K, N)` (kept by an earlier forward of the same operands).
/// Returns a copy of `product` as the output of a matmul node on `(x, w)`, whose backward is the
/// matmul's: `dx[b] = w^T dy[b]`, `dw = sum_b dy[b] x[b]^T`. For `B = 1` both are the products
/// Candle's backward of `w.matmul(x[0])` forms, so the gradients equal that path's too.
/// Activation recomputation uses it to rebuild a unit's graph without running its large
/// products again. CPU and f32 only (the only place recomputation runs).
pub fn replayed_matmul(w: &Tensor, x: &Tensor, product: &Tensor) -> Result<Tensor> {
    let (m, k) = w.dims2()?;
    let (b, xk, n) = x.dims3()?;
    if xk != k {
        bail!("replayed_matmul: weight {:?} does not fit input {:?}", w.dims(), x.dims());
    }
    if product.dims() != [b, m, n] {
        bail!(
            "replayed_matmul: kept product {:?} is not the ({b}, {m}, {n}) of weight {:?} times input {:?}",
            product.dims(),
            w.dims(),
            x.dims()
        );
    }
    if !(x.device().is_cpu() && x.dtype() == DType::F32 && w.dtype() == DType::F32 && product.dtype() == DType::F32) {
        bail!("replayed_matmul: CPU f32 operands only");
    }
    x.contiguous()?.apply_op2(&w.contiguous()?, ReplayedMatmul { product: product.detach().contiguous()? })
}

/// `max(x, 0)`, as Candle's `Tensor::relu`, with the same gradient (`grad * (x >= 0)`) in one
/// pass. Candle's backward of `relu` builds it from four full-size ops (a zero tensor, a
/// comparison, a dtype cast and a product). Any shape; on other devices or dtypes it is
/// Candle's `relu`.
pub fn relu(x: &Tensor) -> Result<Tensor> {
    if !(x.device().is_cpu() && x.dtype() == DType::F32) {
        return x.relu();
    }
    x.contiguous()?.apply_op1(Relu)
}

/// The f32 elements of a contiguous CPU storage, for a custom op's `cpu_fwd`; `op` and `what`
/// name the op and the operand in the error. The one such accessor of the model crates.
pub fn f32_slice<'a>(op: &str, s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let Some((start, end)) = l.contiguous_offsets() else { bail!("{op}: {what} is not contiguous") };
    match s {
        CpuStorage::F32(v) => Ok(&v[start..end]),
        other => bail!("{op}: {what} must be f32, got {:?}", other.dtype()),
    }
}

/// Runs `f` on the f32 elements of a CPU tensor (made contiguous first).
fn with_host<R>(t: &Tensor, op: &str, what: &str, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(cpu) = &*storage else { bail!("{op}: {what} is not on the CPU") };
    Ok(f(f32_slice(op, cpu, layout, what)?))
}

/// `(outer, channels, inner)`: the sizes before, at and after `dim`.
fn split_at(dims: &[usize], dim: usize) -> (usize, usize, usize) {
    (dims[..dim].iter().product(), dims[dim], dims[dim + 1..].iter().product())
}

/// `(x, bias) -> x + bias` along `dim`.
struct BiasAdd {
    dim: usize,
}

impl CustomOp2 for BiasAdd {
    fn name(&self) -> &'static str {
        "add-bias"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice("add_bias", s1, l1, "input")?;
        let bias = f32_slice("add_bias", s2, l2, "bias")?;
        let (_, c, inner) = split_at(l1.dims(), self.dim);
        let mut out = x.to_vec();
        if !out.is_empty() {
            if inner == 1 {
                for row in out.chunks_exact_mut(c) {
                    for (o, &b) in row.iter_mut().zip(bias) {
                        *o += b;
                    }
                }
            } else {
                for (p, plane) in out.chunks_exact_mut(inner).enumerate() {
                    let b = bias[p % c];
                    for o in plane {
                        *o += b;
                    }
                }
            }
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (_, c, inner) = split_at(x.dims(), self.dim);
        let sums = with_host(grad, "add_bias", "the gradient", |g| channel_sums(g, c, inner))?;
        let d_bias = Tensor::from_vec(sums, c, x.device())?;
        Ok((Some(grad.clone()), Some(d_bias)))
    }
}

/// Per-channel sums of `g` viewed as `(outer, c, inner)`: f32 lanes of 8 within a plane of
/// `inner` values (or across the `c`-wide rows when `inner` is 1), f64 across them.
fn channel_sums(g: &[f32], c: usize, inner: usize) -> Vec<f32> {
    let mut acc = vec![0f64; c];
    if g.is_empty() {
        return vec![0.0; c];
    }
    if inner == 1 {
        for row in g.chunks_exact(c) {
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += f64::from(v);
            }
        }
    } else {
        for (p, plane) in g.chunks_exact(inner).enumerate() {
            let mut lanes = [0f32; 8];
            let chunks = plane.chunks_exact(8);
            let rest: f64 = chunks.remainder().iter().map(|&v| f64::from(v)).sum();
            for ch in chunks {
                for l in 0..8 {
                    lanes[l] += ch[l];
                }
            }
            acc[p % c] += lanes.iter().map(|&l| f64::from(l)).sum::<f64>() + rest;
        }
    }
    acc.into_iter().map(|a| a as f32).collect()
}

/// `x -> max(x, 0)`.
struct Relu;

impl candle_core::CustomOp1 for Relu {
    fn name(&self) -> &'static str {
        "relu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice("relu", s, l, "input")?;
        Ok((CpuStorage::F32(x.iter().map(|&v| v.max(0.0)).collect()), l.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let x = x.detach().contiguous()?;
        let (storage, layout) = x.storage_and_layout();
        let Storage::Cpu(cpu) = &*storage else { bail!("relu: the input is not on the CPU") };
        let xs = f32_slice("relu", cpu, layout, "input")?;
        // Candle's arithmetic: the upstream gradient times 1.0 or 0.0 (so a NaN or infinite
        // gradient stays NaN where the input is negative, as in Candle).
        let dx = with_host(grad, "relu", "the gradient", |g| {
            g.iter().zip(xs).map(|(&g, &v)| g * if v >= 0.0 { 1.0 } else { 0.0 }).collect::<Vec<f32>>()
        })?;
        Ok(Some(Tensor::from_vec(dx, x.shape(), x.device())?))
    }
}

/// `(x (B, K, N), w (M, K)) -> (B, M, N)`, `out[b] = w x[b]`.
struct SharedWeightMatmul;

impl CustomOp2 for SharedWeightMatmul {
    fn name(&self) -> &'static str {
        "shared-weight-matmul"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, k, n) = l1.shape().dims3()?;
        let (m, wk) = l2.shape().dims2()?;
        if wk != k {
            bail!("shared_weight_matmul: weight ({m}, {wk}) does not fit input ({b}, {k}, {n})");
        }
        if l1.contiguous_offsets().is_none() || l2.contiguous_offsets().is_none() {
            bail!("shared_weight_matmul: operands must be contiguous");
        }
        // The weight read as a (B, M, K) batch whose batch stride is 0: candle's gemm loop reads
        // the same matrix for every batch element.
        let w_batched = Layout::new(Shape::from((b, m, k)), vec![0, k, 1], l2.start_offset());
        let out = s2.matmul(s1, (b, m, n, k), &w_batched, l1)?;
        Ok((out, Shape::from((b, m, n))))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (b, _, _) = x.dims3()?;
        let (grad, x, w) = (grad.detach().contiguous()?, x.detach(), w.detach());
        // dx[b] = w^T dy[b]: the same op on the transposed weight, without a graph.
        let dx = grad.apply_op2_no_bwd(&w.t()?.contiguous()?, &SharedWeightMatmul)?;
        // dw = sum_b dy[b] x[b]^T, each product (M, N) x (N, K).
        let mut dw = grad.get(0)?.matmul(&x.get(0)?.t()?)?;
        for i in 1..b {
            dw = (dw + grad.get(i)?.matmul(&x.get(i)?.t()?)?)?;
        }
        Ok((Some(dx), Some(dw)))
    }
}

/// `(x (B, K, N), w (M, K)) -> product`, with [`SharedWeightMatmul`]'s backward.
struct ReplayedMatmul {
    product: Tensor,
}

impl CustomOp2 for ReplayedMatmul {
    fn name(&self) -> &'static str {
        "replayed-matmul"
    }

    fn cpu_fwd(&self, _s1: &CpuStorage, _l1: &Layout, _s2: &CpuStorage, _l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let values = with_host(&self.product, "replayed_matmul", "the kept product", <[f32]>::to_vec)?;
        Ok((CpuStorage::F32(values), self.product.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        if x.dim(0)? != 1 {
            return SharedWeightMatmul.bwd(x, w, res, grad);
        }
        // Candle's backward of `w.matmul(x0)`: `dx0 = w^T dy0` (the weight transposed in place)
        // and `dw = dy0 x0^T`.
        let (g, x0, w) = (grad.detach().get(0)?, x.detach().get(0)?, w.detach());
        let dx = w.t()?.matmul(&g)?.unsqueeze(0)?;
        let dw = g.matmul(&x0.t()?)?;
        Ok((Some(dx), Some(dw)))
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};

    use super::*;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.dims(), b.dims());
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    /// Values and both gradients equal the graph form's `broadcast_add` (to f32 rounding of
    /// the sums), for a channel bias of `(B, C, H, W)`, a column bias of `(R, C)` and a bias
    /// on the last dimension.
    #[test]
    fn add_bias_matches_broadcast_add() {
        let dev = Device::Cpu;
        for (shape, dim) in [(vec![2, 5, 3, 7], 1), (vec![130, 9], 1), (vec![4, 6], 0), (vec![3, 2, 11], 2)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, shape.as_slice(), &dev).unwrap()).unwrap();
            let bias = Var::from_tensor(&Tensor::randn(0f32, 1.0, shape[dim], &dev).unwrap()).unwrap();
            let up = Tensor::randn(0f32, 1.0, shape.as_slice(), &dev).unwrap();
            let mut bshape = vec![1; shape.len()];
            bshape[dim] = shape[dim];
            let reference = x.as_tensor().broadcast_add(&bias.as_tensor().reshape(bshape).unwrap()).unwrap();
            let ours = add_bias(x.as_tensor(), bias.as_tensor(), dim).unwrap();
            assert_eq!(max_diff(&ours, &reference), 0.0, "values, {shape:?} dim {dim}");
            let g_ref = (&reference * &up).unwrap().sum_all().unwrap().backward().unwrap();
            let g = (&ours * &up).unwrap().sum_all().unwrap().backward().unwrap();
            for (what, v) in [("x", &x), ("bias", &bias)] {
                let d = max_diff(g.get(v.as_tensor()).unwrap(), g_ref.get(v.as_tensor()).unwrap());
                assert!(d < 1e-4, "d{what}, {shape:?} dim {dim}: {d}");
            }
        }
    }

    /// Values and gradient bit for bit Candle's `relu`, exact zeros (gradient 1 there, as
    /// Candle's `x >= 0`) and a transposed (strided) input included.
    #[test]
    fn relu_equals_candles_relu_bit_for_bit() {
        let dev = Device::Cpu;
        let mut values = Tensor::randn(0f32, 1.0, (6, 35), &dev).unwrap().to_vec2::<f32>().unwrap();
        values[0][..5].fill(0.0);
        values[1][3] = -0.0;
        let x = Var::from_tensor(&Tensor::new(values, &dev).unwrap()).unwrap();
        let up = Tensor::randn(0f32, 1.0, (35, 6), &dev).unwrap();
        let strided = x.as_tensor().t().unwrap();
        let reference = strided.relu().unwrap();
        let ours = relu(&strided).unwrap();
        let bits = |t: &Tensor| -> Vec<u32> {
            t.flatten_all().unwrap().to_vec1::<f32>().unwrap().into_iter().map(f32::to_bits).collect()
        };
        assert_eq!(bits(&ours), bits(&reference));
        let g_ref = (&reference * &up).unwrap().sum_all().unwrap().backward().unwrap();
        let g = (&ours * &up).unwrap().sum_all().unwrap().backward().unwrap();
        assert_eq!(bits(g.get(x.as_tensor()).unwrap()), bits(g_ref.get(x.as_tensor()).unwrap()));
        assert_eq!(g.get(x.as_tensor()).unwrap().to_vec2::<f32>().unwrap()[0][0], up.to_vec2::<f32>().unwrap()[0][0]);
    }

    #[test]
    fn add_bias_rejects_a_bias_of_the_wrong_length() {
        let x = Tensor::zeros((2, 3, 4), DType::F32, &Device::Cpu).unwrap();
        let bias = Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap();
        let err = add_bias(&x, &bias, 1).unwrap_err().to_string();
        assert!(err.contains("expected [3]"), "{err}");
        assert!(add_bias(&x, &bias, 3).is_err());
    }

    /// Values and both gradients equal `w.broadcast_matmul(x)`, at batch 1 and 3.
    #[test]
    fn shared_weight_matmul_matches_broadcast_matmul() {
        let dev = Device::Cpu;
        for (b, m, k, n) in [(1, 4, 3, 5), (3, 7, 6, 33), (2, 16, 24, 40)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, k, n), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (m, k), &dev).unwrap()).unwrap();
            let up = Tensor::randn(0f32, 1.0, (b, m, n), &dev).unwrap();
            let reference = w.as_tensor().broadcast_matmul(x.as_tensor()).unwrap();
            let ours = shared_weight_matmul(w.as_tensor(), x.as_tensor()).unwrap();
            assert!(max_diff(&ours, &reference) < 1e-5, "values at {b}x{m}x{k}x{n}");
            let g_ref = (&reference * &up).unwrap().sum_all().unwrap().backward().unwrap();
            let g = (&ours * &up).unwrap().sum_all().unwrap().backward().unwrap();
            for (what, v) in [("x", &x), ("w", &w)] {
                let d = max_diff(g.get(v.as_tensor()).unwrap(), g_ref.get(v.as_tensor()).unwrap());
                assert!(d < 1e-4, "d{what} at {b}x{m}x{k}x{n}: {d}");
            }
        }
    }

    /// The replayed product gives the kept values and the gradients of the product it replays:
    /// bit for bit Candle's `w.matmul(x0)` at batch 1 and [`shared_weight_matmul`] at batch 3.
    /// A kept product of the wrong shape is refused.
    #[test]
    fn replayed_matmul_has_the_products_gradients() {
        let dev = Device::Cpu;
        let bits = |t: &Tensor| -> Vec<u32> {
            t.flatten_all().unwrap().to_vec1::<f32>().unwrap().into_iter().map(f32::to_bits).collect()
        };
        for (b, m, k, n) in [(1, 7, 6, 33), (3, 7, 6, 33)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, k, n), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (m, k), &dev).unwrap()).unwrap();
            let up = Tensor::randn(0f32, 1.0, (b, m, n), &dev).unwrap();
            let reference = if b == 1 {
                w.as_tensor().matmul(&x.as_tensor().get(0).unwrap()).unwrap().unsqueeze(0).unwrap()
            } else {
                shared_weight_matmul(w.as_tensor(), x.as_tensor()).unwrap()
            };
            let replayed = replayed_matmul(w.as_tensor(), x.as_tensor(), &reference.detach()).unwrap();
            assert_eq!(bits(&replayed), bits(&reference), "values at batch {b}");
            let g_ref = (&reference * &up).unwrap().sum_all().unwrap().backward().unwrap();
            let g = (&replayed * &up).unwrap().sum_all().unwrap().backward().unwrap();
            for (what, v) in [("x", &x), ("w", &w)] {
                let (a, r) = (g.get(v.as_tensor()).unwrap(), g_ref.get(v.as_tensor()).unwrap());
                assert_eq!(bits(a), bits(r), "d{what} at batch {b}");
            }
        }
        let (w, x) =
            (Tensor::zeros((4, 3), DType::F32, &dev).unwrap(), Tensor::zeros((2, 3, 5), DType::F32, &dev).unwrap());
        let wrong = Tensor::zeros((2, 5, 4), DType::F32, &dev).unwrap();
        let err = replayed_matmul(&w, &x, &wrong).unwrap_err().to_string();
        assert!(err.contains("(2, 4, 5)"), "{err}");
    }
}
