//! Depthwise 2-D convolution (stride 1, any kernel size, dilation and padding) as a Candle custom op
//! with a fast, parallel CPU kernel and (with the `cuda` feature) CUDA kernels, forward and
//! backward; candle's grouped `conv2d` is kept as the reference the tests compare against.
//!
//! Candle 0.11.1 runs a grouped convolution as one convolution per channel plus a `cat`, which
//! takes seconds forward+backward for (1, 256, 72, 72) with an 11x11 kernel (docs/BENCHMARKS.md).
//! Here each (batch, channel) plane is one rayon task: the plane is copied once into a
//! zero-padded scratch buffer, then for every output row and kernel row a block of 32 outputs
//! stays in registers while the kernel row's taps add `w * in[y + dy, x + dx..]` from contiguous
//! memory (AVX2 + FMA when the CPU has them, detected at run time; plain code otherwise). The
//! backward pass is built from two more custom ops (no backward of their own): the input
//! gradient is the same correlation with the flipped kernel, and the weight gradient is one dot
//! product per tap, four taps per pass over each row, folded into f64 every 8 rows. The CUDA
//! kernels (src/cuda/depthwise.cu, launched from `depthwise_cuda.rs`) compute the same three
//! results with shared-memory tiles; both backward results are deterministic on either device.

// The kernels take plane geometry as plain integers and index fixed-size register blocks.
#![allow(clippy::too_many_arguments, clippy::needless_range_loop)]

use candle_core::{CpuStorage, CustomOp2, DType, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// Geometry of a stride-1 depthwise convolution: zero padding on each side and dilation.
///
/// `out[b, c, y, x] = sum_{i, j} w[c, 0, i, j] * in[b, c, y + i*dil - pad_top, x + j*dil - pad_left]`,
/// reading zero outside the input. The output is
/// `(H + pad_top + pad_bottom - dil*(KH-1)) x (W + pad_left + pad_right - dil*(KW-1))`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DepthwiseGeometry {
    /// Zero rows added above the input.
    pub pad_top: usize,
    /// Zero rows added below the input.
    pub pad_bottom: usize,
    /// Zero columns added left of the input.
    pub pad_left: usize,
    /// Zero columns added right of the input.
    pub pad_right: usize,
    /// Dilation (spacing between kernel taps), >= 1.
    pub dilation: usize,
}

impl DepthwiseGeometry {
    /// Symmetric padding `pad` on all four sides.
    pub fn symmetric(pad: usize, dilation: usize) -> Self {
        Self { pad_top: pad, pad_bottom: pad, pad_left: pad, pad_right: pad, dilation }
    }

    /// "Same" padding for a `kh x kw` kernel: the output has the input's size. When the total
    /// padding `dil*(k-1)` is odd the extra row/column goes to the bottom/right (PyTorch's
    /// `padding="same"`).
    pub fn same(kh: usize, kw: usize, dilation: usize) -> Self {
        let th = dilation * (kh - 1);
        let tw = dilation * (kw - 1);
        Self { pad_top: th / 2, pad_bottom: th - th / 2, pad_left: tw / 2, pad_right: tw - tw / 2, dilation }
    }

    /// Output height and width for an `h x w` input and a `kh x kw` kernel, or `None` when the
    /// kernel does not fit.
    pub fn output_size(&self, h: usize, w: usize, kh: usize, kw: usize) -> Option<(usize, usize)> {
        let span_h = self.dilation * (kh - 1);
        let span_w = self.dilation * (kw - 1);
        let ph = h + self.pad_top + self.pad_bottom;
        let pw = w + self.pad_left + self.pad_right;
        if kh == 0 || kw == 0 || self.dilation == 0 || ph < span_h + 1 || pw < span_w + 1 {
            return None;
        }
        Some((ph - span_h, pw - span_w))
    }
}

/// Depthwise convolution of `x` (B, C, H, W) with `weight` (C, 1, KH, KW), stride 1, f32.
/// Returns (B, C, H_out, W_out) as given by [`DepthwiseGeometry::output_size`].
///
/// This is the custom op ([`depthwise_conv2d_custom`]) on the CPU and on CUDA (built with the
/// `cuda` feature); other dtypes and devices are an error.
pub fn depthwise_conv2d(x: &Tensor, weight: &Tensor, geom: DepthwiseGeometry) -> Result<Tensor> {
    depthwise_conv2d_custom(x, weight, geom)
}

/// The custom op behind [`depthwise_conv2d`] (f32; CPU, and CUDA with the `cuda` feature), with a
/// backward pass.
pub fn depthwise_conv2d_custom(x: &Tensor, weight: &Tensor, geom: DepthwiseGeometry) -> Result<Tensor> {
    check_args(x, weight, geom)?;
    let x = x.contiguous()?;
    let weight = weight.contiguous()?;
    x.apply_op2(&weight, DepthwiseFwd { geom })
}

/// Candle's grouped `conv2d` (groups = C) computing the same thing as [`depthwise_conv2d`]: the
/// reference the custom op is tested and benchmarked against (any dtype, any device).
pub fn depthwise_conv2d_candle(x: &Tensor, weight: &Tensor, geom: DepthwiseGeometry) -> Result<Tensor> {
    check_shapes(x, weight, geom)?;
    let channels = x.dim(1)?;
    let g = geom;
    if g.pad_top == g.pad_bottom && g.pad_left == g.pad_right && g.pad_top == g.pad_left {
        x.conv2d(weight, g.pad_top, 1, g.dilation, channels)
    } else {
        let padded = x.pad_with_zeros(2, g.pad_top, g.pad_bottom)?.pad_with_zeros(3, g.pad_left, g.pad_right)?;
        padded.conv2d(weight, 0, 1, g.dilation, channels)
    }
}

fn check_args(x: &Tensor, weight: &Tensor, geom: DepthwiseGeometry) -> Result<()> {
    if x.dtype() != DType::F32 || weight.dtype() != DType::F32 {
        candle_core::bail!(
            "depthwise conv: the custom op is f32 only, got input {:?} and weight {:?}",
            x.dtype(),
            weight.dtype()
        );
    }
    if x.device().is_metal() {
        candle_core::bail!("depthwise conv: no Metal kernel (CPU and CUDA only)");
    }
    check_shapes(x, weight, geom)
}

fn check_shapes(x: &Tensor, weight: &Tensor, geom: DepthwiseGeometry) -> Result<()> {
    let (_b, c, h, w) = x.dims4()?;
    let (wc, one, kh, kw) = weight.dims4()?;
    if wc != c || one != 1 {
        candle_core::bail!(
            "depthwise conv: weight {:?} does not match input {:?}: expected ({c}, 1, KH, KW)",
            weight.shape(),
            x.shape()
        );
    }
    if geom.output_size(h, w, kh, kw).is_none() {
        candle_core::bail!(
            "depthwise conv: a {kh}x{kw} kernel at dilation {} does not fit a {h}x{w} input with {geom:?}",
            geom.dilation
        );
    }
    Ok(())
}

/// Forward op: (input (B,C,H,W), weight (C,1,KH,KW)) -> output (B,C,OH,OW).
struct DepthwiseFwd {
    geom: DepthwiseGeometry,
}

/// Input-gradient op: (grad_out (B,C,OH,OW), weight (C,1,KH,KW)) -> grad_in (B,C,H,W).
struct DepthwiseBwdInput {
    geom: DepthwiseGeometry,
    in_h: usize,
    in_w: usize,
}

/// Weight-gradient op: (input (B,C,H,W), grad_out (B,C,OH,OW)) -> grad_weight (C,1,KH,KW).
struct DepthwiseBwdWeight {
    geom: DepthwiseGeometry,
    kh: usize,
    kw: usize,
}

fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    tensor_ops::f32_slice("depthwise conv", s, l, what)
}
/// A plane zero-padded (or cropped) so that a correlation needs no bounds checks:
/// `padded[r, c] = src[r - top, c - left]`, zero outside `src`; `ph x pw` values.
fn pad_plane(src: &[f32], sh: usize, sw: usize, top: isize, left: isize, ph: usize, pw: usize, padded: &mut Vec<f32>) {
    padded.clear();
    padded.resize(ph * pw, 0.0);
    // Columns c of the padded row with 0 <= c - left < sw.
    let c0 = left.max(0) as usize;
    let c1 = (left + sw as isize).clamp(0, pw as isize) as usize;
    if c0 >= c1 {
        return;
    }
    let s0 = (c0 as isize - left) as usize;
    for r in 0..ph {
        let sr = r as isize - top;
        if sr < 0 || sr >= sh as isize {
            continue;
        }
        let src_row = &src[sr as usize * sw + s0..sr as usize * sw + s0 + (c1 - c0)];
        padded[r * pw + c0..r * pw + c1].copy_from_slice(src_row);
    }
}

/// Width of the register block of the correlation and dot kernels (4 AVX registers).
const BLOCK: usize = 32;

#[inline(always)]
fn madd<const FMA: bool>(acc: f32, a: f32, b: f32) -> f32 {
    if FMA { a.mul_add(b, acc) } else { acc + a * b }
}

/// `dst (oh x ow) = sum_{i,j} w[i, j] * padded[y + i*dil, x + j*dil]` with `padded` of width `pw`.
/// For each output row and kernel row, BLOCK output values stay in registers across the kernel
/// row's taps.
#[inline(always)]
fn correlate_body<const FMA: bool>(
    padded: &[f32],
    pw: usize,
    w: &[f32],
    kh: usize,
    kw: usize,
    dil: usize,
    dst: &mut [f32],
    oh: usize,
    ow: usize,
) {
    for y in 0..oh {
        let out_row = &mut dst[y * ow..(y + 1) * ow];
        out_row.fill(0.0);
        for i in 0..kh {
            let row = &padded[(y + i * dil) * pw..(y + i * dil + 1) * pw];
            let taps = &w[i * kw..(i + 1) * kw];
            let mut x = 0;
            while x + BLOCK <= ow {
                let mut acc = [0f32; BLOCK];
                acc.copy_from_slice(&out_row[x..x + BLOCK]);
                for (j, &wt) in taps.iter().enumerate() {
                    let src = &row[x + j * dil..x + j * dil + BLOCK];
                    for l in 0..BLOCK {
                        acc[l] = madd::<FMA>(acc[l], wt, src[l]);
                    }
                }
                out_row[x..x + BLOCK].copy_from_slice(&acc);
                x += BLOCK;
            }
            while x + 8 <= ow {
                let mut acc = [0f32; 8];
                acc.copy_from_slice(&out_row[x..x + 8]);
                for (j, &wt) in taps.iter().enumerate() {
                    let src = &row[x + j * dil..x + j * dil + 8];
                    for l in 0..8 {
                        acc[l] = madd::<FMA>(acc[l], wt, src[l]);
                    }
                }
                out_row[x..x + 8].copy_from_slice(&acc);
                x += 8;
            }
            for xx in x..ow {
                let mut acc = out_row[xx];
                for (j, &wt) in taps.iter().enumerate() {
                    acc = madd::<FMA>(acc, wt, row[xx + j * dil]);
                }
                out_row[xx] = acc;
            }
        }
    }
}

/// `grads[i*kw + j] += sum_{y,x} go[y, x] * padded[y + i*dil, x + j*dil]` with `padded` of width `pw`.
/// Taps are taken four at a time so each 8-wide block of `go` is loaded once for four
/// accumulators held in registers.
#[inline(always)]
fn weight_grad_body<const FMA: bool>(
    padded: &[f32],
    pw: usize,
    go: &[f32],
    oh: usize,
    ow: usize,
    kh: usize,
    kw: usize,
    dil: usize,
    grads: &mut [f32],
) {
    const TAPS: usize = 4;
    let full = ow / 8 * 8;
    for i in 0..kh {
        let mut j0 = 0;
        while j0 < kw {
            let n_taps = TAPS.min(kw - j0);
            let mut acc = [[0f32; 8]; TAPS];
            let mut tail = [0f32; TAPS];
            // f32 lanes are folded into f64 totals every 8 rows, so each f32 partial sum holds
            // at most 8 * ow / 8 products (the weight gradient sums B*OH*OW of them).
            let mut total = [0f64; TAPS];
            for y in 0..oh {
                if y % 8 == 0 {
                    for t in 0..TAPS {
                        total[t] += acc[t].iter().map(|v| *v as f64).sum::<f64>() + tail[t] as f64;
                        acc[t] = [0.0; 8];
                        tail[t] = 0.0;
                    }
                }
                let g = &go[y * ow..(y + 1) * ow];
                let row = &padded[(y + i * dil) * pw..(y + i * dil + 1) * pw];
                if n_taps == TAPS {
                    let offs = [j0 * dil, (j0 + 1) * dil, (j0 + 2) * dil, (j0 + 3) * dil];
                    let mut x = 0;
                    while x < full {
                        let gb = &g[x..x + 8];
                        for t in 0..TAPS {
                            let pb = &row[x + offs[t]..x + offs[t] + 8];
                            for l in 0..8 {
                                acc[t][l] = madd::<FMA>(acc[t][l], gb[l], pb[l]);
                            }
                        }
                        x += 8;
                    }
                } else {
                    for t in 0..n_taps {
                        let off = (j0 + t) * dil;
                        let mut x = 0;
                        while x < full {
                            let (gb, pb) = (&g[x..x + 8], &row[x + off..x + off + 8]);
                            for l in 0..8 {
                                acc[t][l] = madd::<FMA>(acc[t][l], gb[l], pb[l]);
                            }
                            x += 8;
                        }
                    }
                }
                for t in 0..n_taps {
                    let off = (j0 + t) * dil;
                    for xx in full..ow {
                        tail[t] = madd::<FMA>(tail[t], g[xx], row[xx + off]);
                    }
                }
            }
            for t in 0..n_taps {
                let sum = total[t] + acc[t].iter().map(|v| *v as f64).sum::<f64>() + tail[t] as f64;
                grads[i * kw + j0 + t] += sum as f32;
            }
            j0 += n_taps;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn correlate_avx2(
    padded: &[f32],
    pw: usize,
    w: &[f32],
    kh: usize,
    kw: usize,
    dil: usize,
    dst: &mut [f32],
    oh: usize,
    ow: usize,
) {
    correlate_body::<true>(padded, pw, w, kh, kw, dil, dst, oh, ow)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn weight_grad_avx2(
    padded: &[f32],
    pw: usize,
    go: &[f32],
    oh: usize,
    ow: usize,
    kh: usize,
    kw: usize,
    dil: usize,
    grads: &mut [f32],
) {
    weight_grad_body::<true>(padded, pw, go, oh, ow, kh, kw, dil, grads)
}

fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Dispatches [`correlate_body`] to the AVX2+FMA build when the CPU has it.
#[allow(clippy::too_many_arguments)]
fn correlate(
    padded: &[f32],
    pw: usize,
    w: &[f32],
    kh: usize,
    kw: usize,
    dil: usize,
    dst: &mut [f32],
    oh: usize,
    ow: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU supports avx2 and fma (checked above).
        unsafe { correlate_avx2(padded, pw, w, kh, kw, dil, dst, oh, ow) };
        return;
    }
    correlate_body::<false>(padded, pw, w, kh, kw, dil, dst, oh, ow)
}

/// Dispatches [`weight_grad_body`] to the AVX2+FMA build when the CPU has it.
#[allow(clippy::too_many_arguments)]
fn weight_grad(
    padded: &[f32],
    pw: usize,
    go: &[f32],
    oh: usize,
    ow: usize,
    kh: usize,
    kw: usize,
    dil: usize,
    grads: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU supports avx2 and fma (checked above).
        unsafe { weight_grad_avx2(padded, pw, go, oh, ow, kh, kw, dil, grads) };
        return;
    }
    weight_grad_body::<false>(padded, pw, go, oh, ow, kh, kw, dil, grads)
}

/// Correlates every (batch, channel) plane of `src` (B*C planes of `sh x sw`) with its channel's
/// kernel (`kernels`: C kernels of `kh x kw`), reading `src[r - top, c - left]` at padded position
/// `(r, c)`. Returns B*C planes of `oh x ow`. One rayon task per plane.
#[allow(clippy::too_many_arguments)]
fn correlate_planes(
    src: &[f32],
    c: usize,
    sh: usize,
    sw: usize,
    kernels: &[f32],
    kh: usize,
    kw: usize,
    dil: usize,
    top: isize,
    left: isize,
    oh: usize,
    ow: usize,
) -> Vec<f32> {
    let n_planes = src.len() / (sh * sw);
    let (ph, pw) = (oh + dil * (kh - 1), ow + dil * (kw - 1));
    let mut out = vec![0f32; n_planes * oh * ow];
    out.par_chunks_mut(oh * ow).enumerate().for_each_init(Vec::new, |padded, (plane, dst)| {
        let ch = plane % c;
        pad_plane(&src[plane * sh * sw..(plane + 1) * sh * sw], sh, sw, top, left, ph, pw, padded);
        correlate(padded, pw, &kernels[ch * kh * kw..(ch + 1) * kh * kw], kh, kw, dil, dst, oh, ow);
    });
    out
}

impl CustomOp2 for DepthwiseFwd {
    fn name(&self) -> &'static str {
        "depthwise-conv2d"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let input = f32_slice(s1, l1, "input")?;
        let weight = f32_slice(s2, l2, "weight")?;
        let (b, c, h, w) = l1.shape().dims4()?;
        let (_, _, kh, kw) = l2.shape().dims4()?;
        let g = self.geom;
        let (oh, ow) = g.output_size(h, w, kh, kw).expect("checked in depthwise_conv2d_custom");
        let out = correlate_planes(
            input,
            c,
            h,
            w,
            weight,
            kh,
            kw,
            g.dilation,
            g.pad_top as isize,
            g.pad_left as isize,
            oh,
            ow,
        );
        Ok((CpuStorage::F32(out), Shape::from((b, c, oh, ow))))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        let (_, _, h, w) = l1.shape().dims4()?;
        let (_, _, kh, kw) = l2.shape().dims4()?;
        let g = self.geom;
        let (oh, ow) = g.output_size(h, w, kh, kw).expect("checked in depthwise_conv2d_custom");
        crate::depthwise_cuda::correlate(
            s1,
            l1,
            s2,
            l2,
            (kh, kw, g.dilation),
            (g.pad_top as isize, g.pad_left as isize),
            (oh, ow),
            false,
        )
    }

    fn bwd(
        &self,
        input: &Tensor,
        weight: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad_res = grad_res.contiguous()?;
        let (_, _, h, w) = input.dims4()?;
        let (_, _, kh, kw) = weight.dims4()?;
        let grad_input = grad_res.apply_op2_no_bwd(weight, &DepthwiseBwdInput { geom: self.geom, in_h: h, in_w: w })?;
        let grad_weight = input.apply_op2_no_bwd(&grad_res, &DepthwiseBwdWeight { geom: self.geom, kh, kw })?;
        Ok((Some(grad_input), Some(grad_weight)))
    }
}

impl CustomOp2 for DepthwiseBwdInput {
    fn name(&self) -> &'static str {
        "depthwise-conv2d-bwd-input"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let grad_out = f32_slice(s1, l1, "output gradient")?;
        let weight = f32_slice(s2, l2, "weight")?;
        let (b, c, oh, ow) = l1.shape().dims4()?;
        let (_, _, kh, kw) = l2.shape().dims4()?;
        let g = self.geom;
        // grad_in[y, x] = sum_{i,j} w[i, j] grad_out[y - i*d + pad_top, x - j*d + pad_left]: a
        // correlation with the flipped kernel and padding (k-1)*d - pad (negative = crop).
        let mut flipped = vec![0f32; weight.len()];
        for (kernel, out) in weight.chunks(kh * kw).zip(flipped.chunks_mut(kh * kw)) {
            for (dst, src) in out.iter_mut().zip(kernel.iter().rev()) {
                *dst = *src;
            }
        }
        let top = (g.dilation * (kh - 1)) as isize - g.pad_top as isize;
        let left = (g.dilation * (kw - 1)) as isize - g.pad_left as isize;
        let grad_in =
            correlate_planes(grad_out, c, oh, ow, &flipped, kh, kw, g.dilation, top, left, self.in_h, self.in_w);
        Ok((CpuStorage::F32(grad_in), Shape::from((b, c, self.in_h, self.in_w))))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        let (_, _, kh, kw) = l2.shape().dims4()?;
        let g = self.geom;
        // The same flipped-kernel correlation as the CPU path above.
        let top = (g.dilation * (kh - 1)) as isize - g.pad_top as isize;
        let left = (g.dilation * (kw - 1)) as isize - g.pad_left as isize;
        crate::depthwise_cuda::correlate(
            s1,
            l1,
            s2,
            l2,
            (kh, kw, g.dilation),
            (top, left),
            (self.in_h, self.in_w),
            true,
        )
    }
}

impl CustomOp2 for DepthwiseBwdWeight {
    fn name(&self) -> &'static str {
        "depthwise-conv2d-bwd-weight"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let input = f32_slice(s1, l1, "input")?;
        let grad_out = f32_slice(s2, l2, "output gradient")?;
        let (b, c, h, w) = l1.shape().dims4()?;
        let (_, _, oh, ow) = l2.shape().dims4()?;
        let (kh, kw, g) = (self.kh, self.kw, self.geom);
        let (ph, pw) = (oh + g.dilation * (kh - 1), ow + g.dilation * (kw - 1));
        // One task per channel, summing over the batch, so no reduction pass is needed.
        let mut grad_weight = vec![0f32; c * kh * kw];
        grad_weight.par_chunks_mut(kh * kw).enumerate().for_each_init(Vec::new, |padded, (ch, grads)| {
            for bi in 0..b {
                let plane = bi * c + ch;
                let src = &input[plane * h * w..(plane + 1) * h * w];
                pad_plane(src, h, w, g.pad_top as isize, g.pad_left as isize, ph, pw, padded);
                let go = &grad_out[plane * oh * ow..(plane + 1) * oh * ow];
                weight_grad(padded, pw, go, oh, ow, kh, kw, g.dilation, grads);
            }
        });
        Ok((CpuStorage::F32(grad_weight), Shape::from((c, 1, kh, kw))))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> Result<(candle_core::CudaStorage, Shape)> {
        crate::depthwise_cuda::weight_grad(s1, l1, s2, l2, (self.kh, self.kw), self.geom)
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn random(rng: &mut ChaCha8Rng, dims: &[usize]) -> Tensor {
        let n: usize = dims.iter().product();
        let data: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        Tensor::from_vec(data, dims, &Device::Cpu).unwrap()
    }

    fn assert_close(what: &str, got: &Tensor, want: &Tensor) {
        assert_eq!(got.dims(), want.dims(), "{what}: shapes differ");
        let got = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let want = want.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (idx, (g, w)) in got.iter().zip(&want).enumerate() {
            let tol = 1e-5 * w.abs().max(1.0);
            assert!((g - w).abs() <= tol, "{what}[{idx}]: custom {g} vs candle {w} (tol {tol})");
        }
    }

    /// Output, input gradient and weight gradient of the custom op (f32) against candle's grouped
    /// conv2d (f64).
    fn check(seed: u64, (b, c, h, w): (usize, usize, usize, usize), (kh, kw): (usize, usize), geom: DepthwiseGeometry) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let x = random(&mut rng, &[b, c, h, w]);
        let weight = random(&mut rng, &[c, 1, kh, kw]);
        let (oh, ow) = geom.output_size(h, w, kh, kw).unwrap();
        let upstream = random(&mut rng, &[b, c, oh, ow]);
        // The reference is candle's conv2d in f64, so that the comparison measures the custom
        // op's error rather than the f32 rounding of two long sums (the weight gradient sums
        // B*OH*OW products).
        let mut results = Vec::new();
        for custom in [true, false] {
            let dtype = if custom { DType::F32 } else { DType::F64 };
            let xv = Var::from_tensor(&x.to_dtype(dtype).unwrap()).unwrap();
            let wv = Var::from_tensor(&weight.to_dtype(dtype).unwrap()).unwrap();
            let out = if custom {
                depthwise_conv2d_custom(xv.as_tensor(), wv.as_tensor(), geom).unwrap()
            } else {
                depthwise_conv2d_candle(xv.as_tensor(), wv.as_tensor(), geom).unwrap()
            };
            let loss = (&out * &upstream.to_dtype(dtype).unwrap()).unwrap().sum_all().unwrap();
            let grads = loss.backward().unwrap();
            let f32_of = |t: &Tensor| t.to_dtype(DType::F32).unwrap();
            let gx = f32_of(grads.get(xv.as_tensor()).unwrap());
            let gw = f32_of(grads.get(wv.as_tensor()).unwrap());
            results.push((f32_of(&out), gx, gw));
        }
        let ctx = format!("x ({b},{c},{h},{w}) k {kh}x{kw} {geom:?}");
        assert_close(&format!("output, {ctx}"), &results[0].0, &results[1].0);
        assert_close(&format!("grad input, {ctx}"), &results[0].1, &results[1].1);
        assert_close(&format!("grad weight, {ctx}"), &results[0].2, &results[1].2);
    }

    #[test]
    fn matches_candle_odd_kernels_same_padding() {
        for (seed, dil) in [1, 2, 4, 8].into_iter().enumerate() {
            check(seed as u64, (2, 3, 19, 23), (5, 5), DepthwiseGeometry::same(5, 5, dil));
            check(10 + seed as u64, (1, 4, 13, 11), (3, 7), DepthwiseGeometry::same(3, 7, dil));
        }
        check(20, (2, 2, 24, 24), (11, 11), DepthwiseGeometry::same(11, 11, 1));
    }

    #[test]
    fn matches_candle_even_kernels() {
        for (seed, dil) in [1, 2, 4, 8].into_iter().enumerate() {
            // Asymmetric "same" padding (odd total when dil is odd), via explicit zero padding.
            check(30 + seed as u64, (2, 3, 17, 20), (4, 4), DepthwiseGeometry::same(4, 4, dil));
            check(40 + seed as u64, (1, 2, 12, 15), (2, 6), DepthwiseGeometry::same(2, 6, dil));
        }
    }

    #[test]
    fn matches_candle_valid_and_symmetric_padding() {
        check(50, (2, 3, 16, 16), (3, 3), DepthwiseGeometry::symmetric(0, 1));
        check(51, (1, 3, 16, 18), (4, 4), DepthwiseGeometry::symmetric(1, 2));
        check(52, (3, 2, 9, 9), (3, 3), DepthwiseGeometry::symmetric(5, 4));
        check(
            53,
            (1, 1, 20, 7),
            (5, 3),
            DepthwiseGeometry { pad_top: 0, pad_bottom: 4, pad_left: 3, pad_right: 1, dilation: 2 },
        );
        // Padding wider than the kernel's span: the input-gradient correlation crops.
        check(54, (2, 2, 10, 12), (3, 3), DepthwiseGeometry::symmetric(3, 1));
        check(
            55,
            (1, 2, 9, 13),
            (2, 3),
            DepthwiseGeometry { pad_top: 4, pad_bottom: 0, pad_left: 0, pad_right: 5, dilation: 1 },
        );
    }

    #[test]
    fn matches_candle_on_rows_wider_than_the_register_block() {
        // 75 and 72 columns exercise the 32-wide, 8-wide and scalar paths of the kernels.
        check(60, (2, 3, 21, 75), (11, 11), DepthwiseGeometry::same(11, 11, 1));
        check(61, (1, 4, 72, 72), (11, 11), DepthwiseGeometry::same(11, 11, 4));
        check(62, (1, 2, 40, 41), (4, 4), DepthwiseGeometry::same(4, 4, 8));
    }

    #[test]
    fn rejects_mismatched_weight_and_oversized_kernel() {
        let x = Tensor::zeros((1, 3, 8, 8), DType::F32, &Device::Cpu).unwrap();
        let wrong = Tensor::zeros((4, 1, 3, 3), DType::F32, &Device::Cpu).unwrap();
        assert!(depthwise_conv2d(&x, &wrong, DepthwiseGeometry::same(3, 3, 1)).is_err());
        let big = Tensor::zeros((3, 1, 11, 11), DType::F32, &Device::Cpu).unwrap();
        assert!(depthwise_conv2d(&x, &big, DepthwiseGeometry::symmetric(0, 1)).is_err());
        // f64 goes only through the reference.
        let x64 = Tensor::zeros((1, 3, 8, 8), DType::F64, &Device::Cpu).unwrap();
        let w64 = Tensor::zeros((3, 1, 3, 3), DType::F64, &Device::Cpu).unwrap();
        let geom = DepthwiseGeometry::same(3, 3, 1);
        let err = depthwise_conv2d(&x64, &w64, geom).unwrap_err().to_string();
        assert!(err.contains("f32 only"), "{err}");
        assert!(depthwise_conv2d_candle(&x64, &w64, geom).is_ok());
    }
}
