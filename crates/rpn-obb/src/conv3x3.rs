//! The RPN's 3x3, stride-1, padding-1 convolution as a CPU custom op that keeps only its input
//! and weight for backward, and rebuilds the im2col columns there a slab of rows at a time.
//!
//! The graph form (`im2col` as pads, nine narrows and a stack, then one matmul per image) keeps
//! the `(9C, H*W)` columns of every image for backward (191 MB for the paper's 1024 x 72 x 72
//! features, plus the stack's copy), and its backward allocates the columns' gradient, its
//! zero-initialised sum and the nine shifts' padded gradients: about 1 GB at once at the paper's
//! scale, the peak of a paper training step. Here the forward multiplies slabs of a few rows'
//! columns (about 16 MB each), and the backward computes
//!
//! - the weight gradient as nine `(C_out, H*W) x (H*W, C)` products, one per shift, against a
//!   shifted copy of the input (the whole `H*W` reduction in one product, as the graph form's
//!   matmul has it);
//! - the input gradient a slab at a time: `W^T dY` for the slab's columns, added back onto the
//!   input's pixels (col2im).
//!
//! Every element is the same f32 arithmetic in the same order as the graph form's backward
//! (the same gemm reductions, col2im's sums in Candle's backprop order), so the two give the
//! same numbers (tested against [`conv3x3_graph`]).

use candle_core::{CpuStorage, CustomOp2, DType, Device, Layout, Shape, Tensor, bail};
use rayon::prelude::*;

use tensor_ops::f32_slice;

/// Bytes of im2col columns per slab of rows (forward and input gradient).
const SLAB_BYTES: usize = 16 << 20;

/// `(B, C, H, W)` input and `(C_out, C, 3, 3)` weight to `(B, C_out, H*W)`, zero padding 1:
/// output channel `o` at pixel `y * W + x` is `sum_{c, ky, kx} w[o, c, ky, kx] x[c, y+ky-1, x+kx-1]`.
/// On the CPU in f32 the custom op (columns rebuilt in backward); elsewhere [`conv3x3_graph`].
pub fn conv3x3(x: &Tensor, weight: &Tensor) -> candle_core::Result<Tensor> {
    if x.device().is_cpu() && x.dtype() == DType::F32 && weight.dtype() == DType::F32 {
        let rows = slab_rows(x.dim(1)?, x.dim(3)?);
        x.contiguous()?.apply_op2(&weight.contiguous()?, Conv3x3 { slab_rows: rows })
    } else {
        conv3x3_graph(x, weight)
    }
}

/// [`conv3x3`] with slabs of `rows` rows (tests: several slabs on small maps).
#[doc(hidden)]
pub fn conv3x3_with_slabs(x: &Tensor, weight: &Tensor, rows: usize) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op2(&weight.contiguous()?, Conv3x3 { slab_rows: rows.max(1) })
}

/// The graph form of [`conv3x3`]: [`im2col3x3`] and one matmul per image (any device; every
/// intermediate kept for backward). Same shapes and numbers.
pub fn conv3x3_graph(x: &Tensor, weight: &Tensor) -> candle_core::Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    let c_out = weight.dim(0)?;
    // (B, C, 9, H, W) is already (B, 9C, H*W) with row c*9 + ky*3 + kx, the weight's column
    // order, so each image is one (C_out, 9C) x (9C, H*W) matmul with no permuted copy.
    let cols = im2col3x3(x)?.reshape((b, c * 9, h * w))?;
    let wm = weight.reshape((c_out, c * 9))?;
    let per_image = (0..b).map(|i| wm.matmul(&cols.get(i)?)).collect::<candle_core::Result<Vec<_>>>()?;
    Tensor::stack(&per_image, 0)
}

/// The nine shifted copies of `x` (`(B, C, H, W)`, zero-padded by 1) that a 3x3, stride-1
/// convolution reads, stacked as `(B, C, 9, H, W)` with shift `ky * 3 + kx`.
pub(crate) fn im2col3x3(x: &Tensor) -> candle_core::Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    let padded = x.pad_with_zeros(2, 1, 1)?.pad_with_zeros(3, 1, 1)?;
    let mut shifts = Vec::with_capacity(9);
    for ky in 0..3 {
        for kx in 0..3 {
            shifts.push(padded.narrow(2, ky, h)?.narrow(3, kx, w)?);
        }
    }
    Tensor::stack(&shifts, 2)
}

/// Rows per slab so that a slab's `(9C, rows*W)` columns stay near [`SLAB_BYTES`].
fn slab_rows(c: usize, w: usize) -> usize {
    (SLAB_BYTES / (9 * c * w * 4).max(1)).max(1)
}

/// The custom op; `slab_rows` rows of columns per product.
struct Conv3x3 {
    slab_rows: usize,
}

/// The columns of rows `y0..y1` of one image `x` (`(C, H, W)`): `(9C, (y1-y0)*W)`, row
/// `c*9 + ky*3 + kx`, column `(y-y0)*W + x` holding `x[c, y+ky-1, x+kx-1]` (0 outside).
fn im2col_rows(x: &[f32], c: usize, h: usize, w: usize, y0: usize, y1: usize) -> Vec<f32> {
    let n = (y1 - y0) * w;
    let mut cols = vec![0f32; 9 * c * n];
    cols.par_chunks_mut(n).enumerate().for_each(|(row, out)| {
        let (ch, s) = (row / 9, row % 9);
        let (ky, kx) = (s / 3, s % 3);
        let plane = &x[ch * h * w..][..h * w];
        for y in y0..y1 {
            let Some(sy) = (y + ky).checked_sub(1).filter(|&sy| sy < h) else { continue };
            let src = &plane[sy * w..][..w];
            let dst = &mut out[(y - y0) * w..][..w];
            // dst[x] = src[x + kx - 1] where 0 <= x + kx - 1 < w.
            let lo = 1usize.saturating_sub(kx);
            let hi = (w + 1 - kx).min(w);
            dst[lo..hi].copy_from_slice(&src[lo + kx - 1..hi + kx - 1]);
        }
    });
    cols
}

/// One image `x` (`(C, H, W)`) shifted by `(ky - 1, kx - 1)` with zeros outside: `(C, H*W)`,
/// element `(c, y*W + x)` holding `x[c, y+ky-1, x+kx-1]` (the shift's rows of the columns).
fn shifted(x: &[f32], c: usize, h: usize, w: usize, ky: usize, kx: usize) -> Vec<f32> {
    let mut out = vec![0f32; c * h * w];
    out.par_chunks_mut(h * w).zip(x.par_chunks(h * w)).take(c).for_each(|(dst, plane)| {
        for y in 0..h {
            let Some(sy) = (y + ky).checked_sub(1).filter(|&sy| sy < h) else { continue };
            let lo = 1usize.saturating_sub(kx);
            let hi = (w + 1 - kx).min(w);
            dst[y * w + lo..y * w + hi].copy_from_slice(&plane[sy * w + lo + kx - 1..sy * w + hi + kx - 1]);
        }
    });
    out
}

impl CustomOp2 for Conv3x3 {
    fn name(&self) -> &'static str {
        "rpn-conv3x3"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = l1.shape().dims4()?;
        let (c_out, wc, kh, kw) = l2.shape().dims4()?;
        if (wc, kh, kw) != (c, 3, 3) {
            bail!("conv3x3: weight {:?} for an input of {c} channels", l2.shape().dims());
        }
        let x = f32_slice("conv3x3", s1, l1, "input")?;
        let wm = Tensor::from_slice(f32_slice("conv3x3", s2, l2, "weight")?, (c_out, 9 * c), &Device::Cpu)?;
        let hw = h * w;
        let mut out = vec![0f32; b * c_out * hw];
        for (img, out) in out.chunks_mut(c_out * hw).enumerate() {
            let xi = &x[img * c * hw..][..c * hw];
            for y0 in (0..h).step_by(self.slab_rows) {
                let y1 = (y0 + self.slab_rows).min(h);
                let n = (y1 - y0) * w;
                let cols = Tensor::from_vec(im2col_rows(xi, c, h, w, y0, y1), (9 * c, n), &Device::Cpu)?;
                let part = wm.matmul(&cols)?.to_vec2::<f32>()?;
                for (o, row) in part.iter().enumerate() {
                    out[o * hw + y0 * w..][..n].copy_from_slice(row);
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((b, c_out, hw))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (b, c, h, w) = x.dims4()?;
        let c_out = weight.dim(0)?;
        let hw = h * w;
        let xs = x.flatten_all()?.to_vec1::<f32>()?;
        let wm_t = weight.reshape((c_out, 9 * c))?.t()?;
        let grad = grad_res.contiguous()?;
        let mut dw = vec![0f32; c_out * 9 * c];
        let mut dx = vec![0f32; b * c * hw];
        // Candle's backprop visits the per-image matmuls of the graph form last image first.
        for img in (0..b).rev() {
            let xi = &xs[img * c * hw..][..c * hw];
            let g = grad.get(img)?;
            for s in 0..9 {
                let xs_t = Tensor::from_vec(shifted(xi, c, h, w, s / 3, s % 3), (c, hw), &Device::Cpu)?;
                let part = g.matmul(&xs_t.t()?)?.to_vec2::<f32>()?;
                for (o, row) in part.iter().enumerate() {
                    let dst = &mut dw[o * 9 * c..][..9 * c];
                    for (ch, &v) in row.iter().enumerate() {
                        dst[ch * 9 + s] += v;
                    }
                }
            }
            // Each input pixel sums its nine terms from shift 8 down to 0, the order in which
            // the graph form's backprop reaches the shifts. A pixel's terms come from source
            // rows y-1 (shifts 8-6), y (5-3) and y+1 (2-0): slabs in increasing row order and
            // shifts in decreasing order within a slab keep that order across slab borders.
            let dxi = &mut dx[img * c * hw..][..c * hw];
            for y0 in (0..h).step_by(self.slab_rows) {
                let y1 = (y0 + self.slab_rows).min(h);
                let n = (y1 - y0) * w;
                let gs = g.narrow(1, y0 * w, n)?.contiguous()?;
                let dcols = wm_t.matmul(&gs)?.flatten_all()?.to_vec1::<f32>()?;
                dxi.par_chunks_mut(hw).enumerate().for_each(|(ch, plane)| {
                    for s in (0..9).rev() {
                        let (ky, kx) = (s / 3, s % 3);
                        let src = &dcols[(ch * 9 + s) * n..][..n];
                        // Source pixel (r, q) feeds input pixel (r + ky - 1, q + kx - 1).
                        let lo = kx.saturating_sub(1);
                        let hi = (w + kx).saturating_sub(1).min(w);
                        for r in y0..y1 {
                            let Some(y) = (r + ky).checked_sub(1).filter(|&y| y < h) else { continue };
                            let dst = &mut plane[y * w + lo..y * w + hi];
                            let src = &src[(r - y0) * w + lo + 1 - kx..][..hi - lo];
                            for (d, &v) in dst.iter_mut().zip(src) {
                                *d += v;
                            }
                        }
                    }
                });
            }
        }
        let dx = Tensor::from_vec(dx, (b, c, h, w), x.device())?;
        let dw = Tensor::from_vec(dw, (c_out, c, 3, 3), weight.device())?;
        Ok((Some(dx), Some(dw)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    /// Forward and both gradients of the op against the graph form, bit for bit, with one slab
    /// and with several (including a last, shorter one), one image and three (the weight
    /// gradient sums images last first). The channel counts stay above 64: below, gemm takes
    /// its small-matrix path for the per-shift `(C_out, C)` products but not for the graph
    /// form's `(C_out, 9C)` one, and the weight gradient differs in the last bits.
    #[test]
    fn custom_op_equals_graph_form_bit_for_bit() {
        let dev = Device::Cpu;
        for (b, c, c_out, h, w) in [(1, 72, 80, 7, 10), (3, 72, 80, 4, 5)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, c, h, w), &dev).unwrap()).unwrap();
            let wt = Var::from_tensor(&Tensor::randn(0f32, 1.0, (c_out, c, 3, 3), &dev).unwrap()).unwrap();
            let up = Tensor::randn(0f32, 1.0, (b, c_out, h * w), &dev).unwrap();
            let reference = conv3x3_graph(x.as_tensor(), wt.as_tensor()).unwrap();
            let g_ref = (&reference * &up).unwrap().sum_all().unwrap().backward().unwrap();
            for rows in [h, 3, 2] {
                let ours = conv3x3_with_slabs(x.as_tensor(), wt.as_tensor(), rows).unwrap();
                assert_eq!(ours.dims(), reference.dims());
                assert_eq!(max_diff(&ours, &reference), 0.0, "forward, {rows} rows per slab, shape {:?}", x.dims());
                let g = (&ours * &up).unwrap().sum_all().unwrap().backward().unwrap();
                for v in [&x, &wt] {
                    let (a, r) = (g.get(v.as_tensor()).unwrap(), g_ref.get(v.as_tensor()).unwrap());
                    assert_eq!(max_diff(a, r), 0.0, "gradient of {:?}, {rows} rows per slab", v.dims());
                }
            }
        }
    }

    #[test]
    fn weight_for_other_channels_is_an_error() {
        let x = Tensor::zeros((1, 4, 3, 3), DType::F32, &Device::Cpu).unwrap();
        let w = Tensor::zeros((2, 5, 3, 3), DType::F32, &Device::Cpu).unwrap();
        assert!(conv3x3(&x, &w).is_err());
    }
}
