//! ROIAlignRotated (detectron2, aligned) as a Candle custom op: CPU forward and backward, CUDA
//! forward and backward with the `cuda` feature (src/cuda/roi_align_rotated.cu), and a reference
//! built from Candle ops that the tests and benches compare against.
//!
//! Semantics follow detectron2's `ROIAlignRotated_cpu.cpp` line by line (float32):
//! an RoI `[batch, cx, cy, w, h, angle]` in image pixels is scaled by `spatial_scale`
//! (1 / stride) and its centre shifted by -0.5 (the "aligned" continuous-coordinate rule). Each of
//! the `pooled_h x pooled_w` bins averages `grid_h x grid_w` bilinear samples, with
//! `grid = sampling_ratio` when it is positive and `ceil(bin size)` otherwise. The sample at
//! box-frame offset `(xx, yy)` lies at `x = yy sin(t) + xx cos(t) + cx`,
//! `y = yy cos(t) - xx sin(t) + cy`; samples outside `[-1, H] x [-1, W]` contribute 0 and
//! coordinates in `[-1, 0)` are clamped to 0.
//!
//! The CPU backward scatters the same bilinear weights into the feature gradient. It runs in
//! parallel over blocks of 16 `(batch, channel)` planes of the gradient: each plane is written
//! by one task only, so the accumulation is race-free and deterministic. The CUDA backward is a
//! gather in the same order (one thread per image pixel and group of channels), deterministic
//! too; detectron2's CUDA kernel instead scatters with float atomics.
//!
//! On CUDA the RoIs stay on the device: an RoI that the CPU path rejects with an error
//! (non-finite, batch index outside `0..B`, negative size) pools zeros and gets no gradient there.
//! The RoI stage builds its RoIs on the host from validated boxes, so it never passes one.

use candle_core::{CpuStorage, CustomOp2, DType, Layout, Shape, Tensor, bail};
use rayon::prelude::*;

use serde::{Deserialize, Serialize};
use tensor_ops::f32_slice;

/// Settings of the rotated RoI pooler.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoiAlignConfig {
    /// Output bins per side (detectron2 `ROI_BOX_HEAD.POOLER_RESOLUTION` = 7; the RADIATE
    /// baseline keeps it).
    #[serde(default = "default_pooled")]
    pub pooled: usize,
    /// Samples per bin side; 0 = adaptive `ceil(bin size)` (detectron2
    /// `ROI_BOX_HEAD.POOLER_SAMPLING_RATIO` = 0).
    #[serde(default)]
    pub sampling_ratio: usize,
}

fn default_pooled() -> usize {
    7
}

impl Default for RoiAlignConfig {
    fn default() -> Self {
        Self { pooled: default_pooled(), sampling_ratio: 0 }
    }
}

/// Pools `rois` from `features` with ROIAlignRotated.
///
/// `features`: `(B, C, H, W)` f32. `rois`: `(R, 6)` f32, rows `[batch_idx, cx, cy, w, h, angle]`
/// in image pixels (angle in degrees, detectron2 XYWHA). `spatial_scale` = 1 / stride.
/// Returns `(R, C, pooled, pooled)`. Differentiable with respect to `features` (not `rois`).
/// The custom op on the CPU and on CUDA (with the `cuda` feature); Metal is an error.
pub fn roi_align_rotated(
    features: &Tensor,
    rois: &Tensor,
    spatial_scale: f32,
    cfg: RoiAlignConfig,
) -> candle_core::Result<Tensor> {
    let (b, c, h, w) = check_inputs(features, rois, cfg)?;
    if features.device().is_metal() {
        bail!("roi_align_rotated: no Metal kernel (CPU and CUDA only)");
    }
    let op = RoiAlignRotated { spatial_scale, cfg, features_dims: (b, c, h, w) };
    features.contiguous()?.apply_op2(&rois.contiguous()?, op)
}

/// ROIAlignRotated written with ordinary Candle ops (`index_select` on the flattened map, a
/// broadcast multiply by the bilinear weights and a sum), so it runs and differentiates on any
/// device: the reference the custom op's tests and benches compare against. The sampling
/// positions and weights depend only on the RoIs (which are never differentiated) and are
/// computed on the host. Same inputs and output as [`roi_align_rotated`]; slower and heavier in
/// memory, processed in chunks of RoIs.
pub fn roi_align_rotated_composed(
    features: &Tensor,
    rois: &Tensor,
    spatial_scale: f32,
    cfg: RoiAlignConfig,
) -> candle_core::Result<Tensor> {
    let (b, c, h, w) = check_inputs(features, rois, cfg)?;
    let n_rois = rois.dim(0)?;
    let bins = cfg.pooled * cfg.pooled;
    if n_rois == 0 {
        return Tensor::zeros((0, c, cfg.pooled, cfg.pooled), DType::F32, features.device());
    }
    let rois_host: Vec<f32> = rois.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
    let plans = plan_all(&rois_host, b, h, w, spatial_scale, cfg)?;
    // (C, B*H*W): each channel's planes of all images side by side.
    let flat = features.transpose(0, 1)?.contiguous()?.reshape((c, b * h * w))?;
    // Keep each gathered chunk near 64 Mi floats.
    let max_per_bin = plans.iter().map(|p| p.grid_h * p.grid_w).max().unwrap_or(1).max(1);
    let per_roi = c * bins * max_per_bin * 4;
    let chunk = ((64usize << 20) / per_roi.max(1)).clamp(1, n_rois);
    let mut outputs = Vec::new();
    for start in (0..n_rois).step_by(chunk) {
        let end = (start + chunk).min(n_rois);
        let slots = max_per_bin * 4;
        let mut idx = vec![0u32; (end - start) * bins * slots];
        let mut wts = vec![0f32; idx.len()];
        for (r, plan) in plans[start..end].iter().enumerate() {
            let per_bin = plan.grid_h * plan.grid_w;
            let base_plane = plan.batch * h * w;
            for bin in 0..bins {
                for s in 0..per_bin {
                    let sample = &plan.samples[bin * per_bin + s];
                    for k in 0..4 {
                        let slot = (r * bins + bin) * slots + s * 4 + k;
                        idx[slot] = (base_plane + sample.pos[k] as usize) as u32;
                        wts[slot] = sample.w[k] / plan.count;
                    }
                }
            }
        }
        let n = idx.len();
        let idx = Tensor::from_vec(idx, n, features.device())?;
        let wts = Tensor::from_vec(wts, (1, n), features.device())?;
        let gathered = flat.index_select(&idx, 1)?.broadcast_mul(&wts)?;
        let pooled = gathered.reshape((c, (end - start) * bins, slots))?.sum(2)?;
        let pooled = pooled.reshape((c, end - start, cfg.pooled, cfg.pooled))?.transpose(0, 1)?;
        outputs.push(pooled.contiguous()?);
    }
    Tensor::cat(&outputs, 0)
}

/// The custom op: forward on the CPU; its backward is a second custom op, [`RoiAlignRotatedBackward`].
#[derive(Clone, Copy, Debug)]
struct RoiAlignRotated {
    spatial_scale: f32,
    cfg: RoiAlignConfig,
    features_dims: (usize, usize, usize, usize),
}

impl CustomOp2 for RoiAlignRotated {
    fn name(&self) -> &'static str {
        "roi_align_rotated"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let features = f32_slice("roi_align_rotated", s1, l1, "features")?;
        let rois = f32_slice("roi_align_rotated", s2, l2, "rois")?;
        let (b, c, h, w) = self.features_dims;
        let out = forward_cpu(features, rois, (b, c, h, w), self.spatial_scale, self.cfg)?;
        let n_rois = rois.len() / 6;
        Ok((CpuStorage::F32(out), Shape::from((n_rois, c, self.cfg.pooled, self.cfg.pooled))))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> candle_core::Result<(candle_core::CudaStorage, Shape)> {
        crate::roi_align_cuda::forward(s1, l1, s2, l2, self.spatial_scale, self.cfg)
    }

    fn bwd(
        &self,
        _features: &Tensor,
        rois: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let op = RoiAlignRotatedBackward {
            spatial_scale: self.spatial_scale,
            cfg: self.cfg,
            features_dims: self.features_dims,
        };
        let grad = grad_res.contiguous()?.apply_op2_no_bwd(&rois.contiguous()?, &op)?;
        Ok((Some(grad), None))
    }
}

/// The gradient of ROIAlignRotated with respect to the features: inputs `(grad_out (R, C, P, P),
/// rois (R, 6))`, output `(B, C, H, W)`.
#[derive(Clone, Copy, Debug)]
struct RoiAlignRotatedBackward {
    spatial_scale: f32,
    cfg: RoiAlignConfig,
    features_dims: (usize, usize, usize, usize),
}

impl CustomOp2 for RoiAlignRotatedBackward {
    fn name(&self) -> &'static str {
        "roi_align_rotated_backward"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let grad_out = f32_slice("roi_align_rotated", s1, l1, "grad_out")?;
        let rois = f32_slice("roi_align_rotated", s2, l2, "rois")?;
        let (b, c, h, w) = self.features_dims;
        let grad = backward_cpu(grad_out, rois, (b, c, h, w), self.spatial_scale, self.cfg)?;
        Ok((CpuStorage::F32(grad), Shape::from((b, c, h, w))))
    }

    #[cfg(feature = "cuda")]
    fn cuda_fwd(
        &self,
        s1: &candle_core::CudaStorage,
        l1: &Layout,
        s2: &candle_core::CudaStorage,
        l2: &Layout,
    ) -> candle_core::Result<(candle_core::CudaStorage, Shape)> {
        crate::roi_align_cuda::backward(s1, l1, s2, l2, self.spatial_scale, self.cfg, self.features_dims)
    }
}

/// Forward on host slices: `features` `(B, C, H, W)` row-major, `rois` `(R, 6)`. Returns
/// `(R, C, P, P)` row-major.
///
/// Channels last: the map is first copied to `(B, H, W, C)`, so that each bilinear tap reads
/// one contiguous run of `C` values (a vectorisable multiply-add per tap) instead of `C`
/// scattered loads from `C` planes. Each output value is the same sum in the same order as
/// [`forward_cpu_planar`], the path it replaces, so the two agree bit for bit (test
/// `channels_last_forward_equals_planar_bit_for_bit`; bench `roi_align_rotated/fwd/*`,
/// docs/BENCHMARKS.md).
#[doc(hidden)]
pub fn forward_cpu(
    features: &[f32],
    rois: &[f32],
    dims: (usize, usize, usize, usize),
    spatial_scale: f32,
    cfg: RoiAlignConfig,
) -> candle_core::Result<Vec<f32>> {
    let (_, c, h, w) = dims;
    let bins = cfg.pooled * cfg.pooled;
    let (plans, mut out) = plan_output(rois, dims, spatial_scale, cfg)?;
    if out.is_empty() {
        return Ok(out);
    }
    let hwc = channels_last(features, dims);
    out.par_chunks_mut(c * bins).zip(plans.par_iter()).for_each(|(roi_out, plan)| {
        let per_bin = plan.grid_h * plan.grid_w;
        let image = &hwc[plan.batch * h * w * c..][..h * w * c];
        let mut acc = vec![0f32; c];
        for bin in 0..bins {
            acc.fill(0.0);
            for s in &plan.samples[bin * per_bin..(bin + 1) * per_bin] {
                let [p0, p1, p2, p3] = s.pos.map(|p| &image[p as usize * c..][..c]);
                let [w0, w1, w2, w3] = s.w;
                for ((((a, &v0), &v1), &v2), &v3) in acc.iter_mut().zip(p0).zip(p1).zip(p2).zip(p3) {
                    *a += w0 * v0 + w1 * v1 + w2 * v2 + w3 * v3;
                }
            }
            for (ch, &a) in acc.iter().enumerate() {
                roi_out[ch * bins + bin] = a / plan.count;
            }
        }
    });
    Ok(out)
}

/// Both forwards' start: the sampling plan of every RoI and the zeroed `(R, C, P, P)` output
/// (empty when there is nothing to pool: no RoI, no channel or no bin).
fn plan_output(
    rois: &[f32],
    (b, c, h, w): (usize, usize, usize, usize),
    spatial_scale: f32,
    cfg: RoiAlignConfig,
) -> candle_core::Result<(Vec<RoiPlan>, Vec<f32>)> {
    let plans = plan_all(rois, b, h, w, spatial_scale, cfg)?;
    let out = vec![0f32; plans.len() * c * cfg.pooled * cfg.pooled];
    Ok((plans, out))
}

/// `(B, C, H, W)` -> `(B, H, W, C)`, 64 positions of one image at a time: each channel's run of
/// 64 is read at once, and the 64 x C block written stays in cache (256 KiB at C = 1024).
fn channels_last(features: &[f32], (b, c, h, w): (usize, usize, usize, usize)) -> Vec<f32> {
    const TILE: usize = 64;
    let hw = h * w;
    let mut out = vec![0f32; b * hw * c];
    out.par_chunks_mut(hw * c).enumerate().for_each(|(bi, out_image)| {
        let image = &features[bi * c * hw..][..c * hw];
        out_image.par_chunks_mut(TILE * c).enumerate().for_each(|(t, chunk)| {
            let (p0, n) = (t * TILE, chunk.len() / c);
            for ch in 0..c {
                let plane = &image[ch * hw + p0..][..n];
                for (j, &v) in plane.iter().enumerate() {
                    chunk[j * c + ch] = v;
                }
            }
        });
    });
    out
}

/// The forward as it was: per RoI, per channel, the taps gathered from that channel's plane.
/// Kept as the reference [`forward_cpu`] is tested and benchmarked against.
#[doc(hidden)]
pub fn forward_cpu_planar(
    features: &[f32],
    rois: &[f32],
    dims: (usize, usize, usize, usize),
    spatial_scale: f32,
    cfg: RoiAlignConfig,
) -> candle_core::Result<Vec<f32>> {
    let (_, c, h, w) = dims;
    let bins = cfg.pooled * cfg.pooled;
    let (plans, mut out) = plan_output(rois, dims, spatial_scale, cfg)?;
    if out.is_empty() {
        return Ok(out);
    }
    out.par_chunks_mut(c * bins).zip(plans.par_iter()).for_each(|(roi_out, plan)| {
        let per_bin = plan.grid_h * plan.grid_w;
        for (ch, chan_out) in roi_out.chunks_mut(bins).enumerate() {
            let plane = &features[(plan.batch * c + ch) * h * w..][..h * w];
            for (bin, value) in chan_out.iter_mut().enumerate() {
                let mut acc = 0f32;
                for s in &plan.samples[bin * per_bin..(bin + 1) * per_bin] {
                    acc += s.w[0] * plane[s.pos[0] as usize]
                        + s.w[1] * plane[s.pos[1] as usize]
                        + s.w[2] * plane[s.pos[2] as usize]
                        + s.w[3] * plane[s.pos[3] as usize];
                }
                *value = acc / plan.count;
            }
        }
    });
    Ok(out)
}

/// Backward on host slices: `grad_out` `(R, C, P, P)`; returns the feature gradient `(B, C, H, W)`.
pub(crate) fn backward_cpu(
    grad_out: &[f32],
    rois: &[f32],
    dims: (usize, usize, usize, usize),
    spatial_scale: f32,
    cfg: RoiAlignConfig,
) -> candle_core::Result<Vec<f32>> {
    let (b, c, h, w) = dims;
    let bins = cfg.pooled * cfg.pooled;
    let plans = plan_all(rois, b, h, w, spatial_scale, cfg)?;
    if grad_out.len() != plans.len() * c * bins {
        bail!(
            "roi_align_rotated backward: grad_out has {} values, expected {} x {c} x {bins}",
            grad_out.len(),
            plans.len()
        );
    }
    let mut by_batch: Vec<Vec<usize>> = vec![Vec::new(); b];
    for (r, plan) in plans.iter().enumerate() {
        by_batch[plan.batch].push(r);
    }
    let mut grad = vec![0f32; b * c * h * w];
    if h * w == 0 || c == 0 {
        return Ok(grad);
    }
    // Blocks of BLOCK channel planes of one image: each block is written by one task only, and
    // reading each RoI's sampling plan once per block (not once per channel) keeps it cheap.
    const BLOCK: usize = 16;
    let plane = h * w;
    grad.par_chunks_mut(c * plane).enumerate().for_each(|(batch, image_grad)| {
        image_grad.par_chunks_mut(BLOCK * plane).enumerate().for_each(|(blk, block)| {
            let c0 = blk * BLOCK;
            let nc = block.len() / plane;
            let mut g = [0f32; BLOCK];
            for &r in &by_batch[batch] {
                let p = &plans[r];
                let per_bin = p.grid_h * p.grid_w;
                for bin in 0..bins {
                    for (j, gj) in g.iter_mut().enumerate().take(nc) {
                        *gj = grad_out[(r * c + c0 + j) * bins + bin] / p.count;
                    }
                    for s in &p.samples[bin * per_bin..(bin + 1) * per_bin] {
                        if s.w == [0.0; 4] {
                            continue;
                        }
                        for (j, &gj) in g.iter().enumerate().take(nc) {
                            let dst = &mut block[j * plane..(j + 1) * plane];
                            for k in 0..4 {
                                dst[s.pos[k] as usize] += gj * s.w[k];
                            }
                        }
                    }
                }
            }
        });
    });
    Ok(grad)
}

/// One bilinear sample: four neighbour offsets within a `(H, W)` plane and their weights
/// (all 0 for a sample outside the map).
#[derive(Clone, Copy, Debug, Default)]
struct Sample {
    pos: [u32; 4],
    w: [f32; 4],
}

/// Where one RoI samples the map: `samples` in order (bin row, bin col, grid row, grid col).
#[derive(Debug)]
struct RoiPlan {
    batch: usize,
    grid_h: usize,
    grid_w: usize,
    /// `max(grid_h * grid_w, 1)`, detectron2's divisor.
    count: f32,
    samples: Vec<Sample>,
}

fn plan_all(
    rois: &[f32],
    b: usize,
    h: usize,
    w: usize,
    spatial_scale: f32,
    cfg: RoiAlignConfig,
) -> candle_core::Result<Vec<RoiPlan>> {
    if rois.len() % 6 != 0 {
        bail!("roi_align_rotated: rois hold {} values, not a multiple of 6", rois.len());
    }
    rois.par_chunks(6).enumerate().map(|(r, roi)| plan_roi(r, roi, b, h, w, spatial_scale, cfg)).collect()
}

/// detectron2 `pre_calc_for_bilinear_interpolate` for one RoI.
fn plan_roi(
    r: usize,
    roi: &[f32],
    b: usize,
    h: usize,
    w: usize,
    spatial_scale: f32,
    cfg: RoiAlignConfig,
) -> candle_core::Result<RoiPlan> {
    if roi.iter().any(|v| !v.is_finite()) {
        bail!("roi_align_rotated: roi {r} is not finite: {roi:?}");
    }
    let batch = roi[0];
    if batch < 0.0 || batch.fract() != 0.0 || batch as usize >= b {
        bail!("roi_align_rotated: roi {r} has batch index {batch}, expected an integer in 0..{b}");
    }
    let pooled = cfg.pooled as f32;
    let offset = 0.5f32;
    let center_w = roi[1] * spatial_scale - offset;
    let center_h = roi[2] * spatial_scale - offset;
    let roi_w = roi[3] * spatial_scale;
    let roi_h = roi[4] * spatial_scale;
    if roi_w < 0.0 || roi_h < 0.0 {
        bail!("roi_align_rotated: roi {r} has negative size {} x {}", roi[3], roi[4]);
    }
    let theta = (f64::from(roi[5]) * std::f64::consts::PI / 180.0) as f32;
    let (sin_t, cos_t) = theta.sin_cos();
    let bin_h = roi_h / pooled;
    let bin_w = roi_w / pooled;
    let grid_h = if cfg.sampling_ratio > 0 { cfg.sampling_ratio } else { (roi_h / pooled).ceil() as usize };
    let grid_w = if cfg.sampling_ratio > 0 { cfg.sampling_ratio } else { (roi_w / pooled).ceil() as usize };
    let count = (grid_h * grid_w).max(1) as f32;
    let start_h = -roi_h / 2.0;
    let start_w = -roi_w / 2.0;
    let mut samples = Vec::with_capacity(cfg.pooled * cfg.pooled * grid_h * grid_w);
    for ph in 0..cfg.pooled {
        for pw in 0..cfg.pooled {
            for iy in 0..grid_h {
                let yy = start_h + ph as f32 * bin_h + (iy as f32 + 0.5) * bin_h / grid_h as f32;
                for ix in 0..grid_w {
                    let xx = start_w + pw as f32 * bin_w + (ix as f32 + 0.5) * bin_w / grid_w as f32;
                    let y = yy * cos_t - xx * sin_t + center_h;
                    let x = yy * sin_t + xx * cos_t + center_w;
                    samples.push(bilinear_sample(y, x, h, w));
                }
            }
        }
    }
    Ok(RoiPlan { batch: batch as usize, grid_h, grid_w, count, samples })
}

/// detectron2's bilinear weights at `(y, x)` in a `(h, w)` plane.
fn bilinear_sample(mut y: f32, mut x: f32, h: usize, w: usize) -> Sample {
    let (hf, wf) = (h as f32, w as f32);
    if y < -1.0 || y > hf || x < -1.0 || x > wf || h == 0 || w == 0 {
        return Sample::default();
    }
    if y < 0.0 {
        y = 0.0;
    }
    if x < 0.0 {
        x = 0.0;
    }
    let mut y_low = y as usize;
    let mut x_low = x as usize;
    let y_high;
    let x_high;
    if y_low >= h - 1 {
        y_low = h - 1;
        y_high = h - 1;
        y = y_low as f32;
    } else {
        y_high = y_low + 1;
    }
    if x_low >= w - 1 {
        x_low = w - 1;
        x_high = w - 1;
        x = x_low as f32;
    } else {
        x_high = x_low + 1;
    }
    let ly = y - y_low as f32;
    let lx = x - x_low as f32;
    let hy = 1.0 - ly;
    let hx = 1.0 - lx;
    Sample {
        pos: [
            (y_low * w + x_low) as u32,
            (y_low * w + x_high) as u32,
            (y_high * w + x_low) as u32,
            (y_high * w + x_high) as u32,
        ],
        w: [hy * hx, hy * lx, ly * hx, ly * lx],
    }
}

fn check_inputs(
    features: &Tensor,
    rois: &Tensor,
    cfg: RoiAlignConfig,
) -> candle_core::Result<(usize, usize, usize, usize)> {
    let (b, c, h, w) = features.dims4()?;
    if features.dtype() != DType::F32 || rois.dtype() != DType::F32 {
        bail!("roi_align_rotated: expected f32 features and rois, got {:?} and {:?}", features.dtype(), rois.dtype());
    }
    let (_, six) = rois.dims2()?;
    if six != 6 {
        bail!("roi_align_rotated: rois must be (R, 6) [batch, cx, cy, w, h, angle], got {:?}", rois.dims());
    }
    if cfg.pooled == 0 {
        bail!("roi_align_rotated: pooled size must be positive");
    }
    if (h * w) as u64 > u64::from(u32::MAX) || (b * h * w) as u64 > u64::from(u32::MAX) {
        bail!("roi_align_rotated: feature map {b}x{h}x{w} too large for u32 indices");
    }
    Ok((b, c, h, w))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A direct scalar ROIAlignRotated: one output value at a time, computing every sample's
    /// bilinear interpolation from scratch (detectron2's `bilinear_interpolate` form).
    fn reference(
        features: &[f32],
        dims: (usize, usize, usize, usize),
        rois: &[[f32; 6]],
        scale: f32,
        cfg: RoiAlignConfig,
    ) -> Vec<f32> {
        let (_b, c, h, w) = dims;
        let p = cfg.pooled;
        let mut out = Vec::new();
        for roi in rois {
            let bi = roi[0] as usize;
            let (cx, cy) = (roi[1] * scale - 0.5, roi[2] * scale - 0.5);
            let (rw, rh) = (roi[3] * scale, roi[4] * scale);
            let t = (f64::from(roi[5]) * std::f64::consts::PI / 180.0) as f32;
            let gh = if cfg.sampling_ratio > 0 { cfg.sampling_ratio } else { (rh / p as f32).ceil() as usize };
            let gw = if cfg.sampling_ratio > 0 { cfg.sampling_ratio } else { (rw / p as f32).ceil() as usize };
            for ch in 0..c {
                let plane = &features[(bi * c + ch) * h * w..][..h * w];
                let at = |yy: usize, xx: usize| plane[yy * w + xx];
                for ph in 0..p {
                    for pw in 0..p {
                        let mut acc = 0f32;
                        for iy in 0..gh {
                            for ix in 0..gw {
                                let yy = -rh / 2.0
                                    + ph as f32 * rh / p as f32
                                    + (iy as f32 + 0.5) * (rh / p as f32) / gh as f32;
                                let xx = -rw / 2.0
                                    + pw as f32 * rw / p as f32
                                    + (ix as f32 + 0.5) * (rw / p as f32) / gw as f32;
                                let mut y = yy * t.cos() - xx * t.sin() + cy;
                                let mut x = yy * t.sin() + xx * t.cos() + cx;
                                if y < -1.0 || y > h as f32 || x < -1.0 || x > w as f32 {
                                    continue;
                                }
                                y = y.max(0.0);
                                x = x.max(0.0);
                                let (mut y0, mut x0) = (y.floor() as usize, x.floor() as usize);
                                let (y1, x1);
                                if y0 >= h - 1 {
                                    y0 = h - 1;
                                    y1 = h - 1;
                                    y = y0 as f32;
                                } else {
                                    y1 = y0 + 1;
                                }
                                if x0 >= w - 1 {
                                    x0 = w - 1;
                                    x1 = w - 1;
                                    x = x0 as f32;
                                } else {
                                    x1 = x0 + 1;
                                }
                                let (ly, lx) = (y - y0 as f32, x - x0 as f32);
                                acc += (1.0 - ly) * (1.0 - lx) * at(y0, x0)
                                    + (1.0 - ly) * lx * at(y0, x1)
                                    + ly * (1.0 - lx) * at(y1, x0)
                                    + ly * lx * at(y1, x1);
                            }
                        }
                        out.push(acc / (gh * gw).max(1) as f32);
                    }
                }
            }
        }
        out
    }

    fn random_case(
        seed: u64,
        dims: (usize, usize, usize, usize),
        n_rois: usize,
        stride: f32,
    ) -> (Vec<f32>, Vec<[f32; 6]>) {
        let (b, c, h, w) = dims;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let feats: Vec<f32> = (0..b * c * h * w).map(|_| rng.random_range(-1.0..1.0)).collect();
        let rois = (0..n_rois)
            .map(|_| {
                [
                    rng.random_range(0..b) as f32,
                    rng.random_range(-10.0..(w as f32 * stride + 10.0)),
                    rng.random_range(-10.0..(h as f32 * stride + 10.0)),
                    rng.random_range(1.0..(w as f32 * stride)),
                    rng.random_range(1.0..(h as f32 * stride)),
                    rng.random_range(-180.0..180.0),
                ]
            })
            .collect();
        (feats, rois)
    }

    fn tensors(feats: &[f32], dims: (usize, usize, usize, usize), rois: &[[f32; 6]]) -> (Tensor, Tensor) {
        let f = Tensor::from_slice(feats, dims, &Device::Cpu).unwrap();
        let flat: Vec<f32> = rois.iter().flatten().copied().collect();
        let r = Tensor::from_vec(flat, (rois.len(), 6), &Device::Cpu).unwrap();
        (f, r)
    }

    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn forward_matches_direct_reference() {
        for (seed, ratio) in [(1, 0), (2, 2), (3, 1)] {
            let dims = (2, 3, 9, 11);
            let cfg = RoiAlignConfig { pooled: 7, sampling_ratio: ratio };
            let (feats, rois) = random_case(seed, dims, 12, 4.0);
            let (f, r) = tensors(&feats, dims, &rois);
            let got = roi_align_rotated(&f, &r, 0.25, cfg).unwrap();
            assert_eq!(got.dims(), &[12, 3, 7, 7]);
            let got: Vec<f32> = got.flatten_all().unwrap().to_vec1().unwrap();
            let want = reference(&feats, dims, &rois, 0.25, cfg);
            let diff = max_abs_diff(&got, &want);
            assert!(diff < 1e-5, "seed {seed} ratio {ratio}: max diff {diff}");
        }
    }

    #[test]
    fn channels_last_forward_equals_planar_bit_for_bit() {
        // Channel counts below, at and across the transpose's 64-wide tiles, and positions
        // (11 x 13 = 143) that leave a partial tile per image.
        for (seed, c, ratio) in [(4, 3, 2), (5, 64, 0), (6, 130, 2)] {
            let dims = (2, c, 11, 13);
            let cfg = RoiAlignConfig { pooled: 7, sampling_ratio: ratio };
            let (feats, rois) = random_case(seed, dims, 9, 8.0);
            let flat: Vec<f32> = rois.iter().flatten().copied().collect();
            let got = forward_cpu(&feats, &flat, dims, 0.125, cfg).unwrap();
            let want = forward_cpu_planar(&feats, &flat, dims, 0.125, cfg).unwrap();
            assert_eq!(got.len(), 9 * c * 49);
            assert!(got.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()), "seed {seed}, {c} channels");
        }
        let empty = forward_cpu(&[0.0; 6], &[], (1, 1, 2, 3), 1.0, RoiAlignConfig::default()).unwrap();
        assert!(empty.is_empty());
    }

    #[test]
    fn axis_aligned_roi_on_linear_ramp_gives_bin_centres() {
        // f(y, x) = x on a 1x1x8x8 map: an unrotated RoI covering pixels 2..6 (stride 1) with one
        // sample per bin reads x at the bin centres minus the 0.5 alignment shift.
        let (h, w) = (8, 8);
        let feats: Vec<f32> = (0..h * w).map(|i| (i % w) as f32).collect();
        let (f, r) = tensors(&feats, (1, 1, h, w), &[[0.0, 4.0, 4.0, 4.0, 4.0, 0.0]]);
        let cfg = RoiAlignConfig { pooled: 2, sampling_ratio: 1 };
        let got: Vec<f32> = roi_align_rotated(&f, &r, 1.0, cfg).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        // Centre 3.5 (after -0.5), bins of width 2: sample x = 3.5 - 1 = 2.5 and 3.5 + 1 = 4.5.
        assert_eq!(got, vec![2.5, 4.5, 2.5, 4.5]);
        // Rotated by 90 degrees CCW, the box's x axis points up the image: the first bin column
        // now samples the lower half (larger y) and x becomes constant along bin rows.
        let (_, r90) = tensors(&feats, (1, 1, h, w), &[[0.0, 4.0, 4.0, 4.0, 4.0, 90.0]]);
        let got: Vec<f32> = roi_align_rotated(&f, &r90, 1.0, cfg).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        // x = yy sin(t) + xx cos(t) + cx = yy + 3.5: bin row 0 (yy = -1) -> 2.5, row 1 -> 4.5.
        for (g, e) in got.iter().zip([2.5, 2.5, 4.5, 4.5]) {
            assert!((g - e).abs() < 1e-5, "{got:?}");
        }
    }

    #[test]
    fn backward_matches_finite_differences() {
        // The output is linear in the features, so central differences are exact up to rounding.
        let dims = (2, 2, 6, 7);
        let cfg = RoiAlignConfig { pooled: 3, sampling_ratio: 0 };
        let (feats, rois) = random_case(7, dims, 6, 3.0);
        let (f, r) = tensors(&feats, dims, &rois);
        let var = candle_core::Var::from_tensor(&f).unwrap();
        let out = roi_align_rotated(var.as_tensor(), &r, 1.0 / 3.0, cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let upstream: Vec<f32> = (0..out.elem_count()).map(|_| rng.random_range(-1.0..1.0)).collect();
        let up = Tensor::from_vec(upstream.clone(), out.dims(), &Device::Cpu).unwrap();
        let loss = (out * &up).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let grad: Vec<f32> = grads.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let objective = |fv: &[f32]| -> f64 {
            let out = reference(fv, dims, &rois, 1.0 / 3.0, cfg);
            out.iter().zip(&upstream).map(|(o, u)| f64::from(*o) * f64::from(*u)).sum()
        };
        let eps = 0.5f32;
        let mut worst = 0f64;
        for i in 0..feats.len() {
            let mut plus = feats.clone();
            plus[i] += eps;
            let mut minus = feats.clone();
            minus[i] -= eps;
            let numeric = (objective(&plus) - objective(&minus)) / (2.0 * f64::from(eps));
            worst = worst.max((numeric - f64::from(grad[i])).abs());
        }
        assert!(worst < 1e-4, "max |analytic - numeric| = {worst}");
        assert!(grad.iter().any(|g| g.abs() > 1e-3), "gradient is all zero");
    }

    #[test]
    fn composed_fallback_matches_custom_op_forward_and_backward() {
        // 20 channels: more than one 16-plane block of the CPU backward, the last one partial.
        let dims = (2, 20, 8, 8);
        let cfg = RoiAlignConfig::default();
        let (feats, rois) = random_case(5, dims, 9, 8.0);
        let (f, r) = tensors(&feats, dims, &rois);
        let var = candle_core::Var::from_tensor(&f).unwrap();
        let a = roi_align_rotated(var.as_tensor(), &r, 0.125, cfg).unwrap();
        let b = roi_align_rotated_composed(var.as_tensor(), &r, 0.125, cfg).unwrap();
        assert_eq!(a.dims(), b.dims());
        let av: Vec<f32> = a.flatten_all().unwrap().to_vec1().unwrap();
        let bv: Vec<f32> = b.flatten_all().unwrap().to_vec1().unwrap();
        assert!(max_abs_diff(&av, &bv) < 1e-5);
        let w = Tensor::arange(0f32, a.elem_count() as f32, &Device::Cpu).unwrap().reshape(a.dims()).unwrap();
        let ga = (a * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let gb = (b * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let ga: Vec<f32> = ga.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let gb: Vec<f32> = gb.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        let scale = ga.iter().fold(1f32, |m, v| m.max(v.abs()));
        assert!(max_abs_diff(&ga, &gb) / scale < 1e-5);
    }

    #[test]
    fn bad_rois_are_errors() {
        let f = Tensor::zeros((1, 1, 4, 4), DType::F32, &Device::Cpu).unwrap();
        let cfg = RoiAlignConfig::default();
        let r = Tensor::from_vec(vec![1f32, 2.0, 2.0, 2.0, 2.0, 0.0], (1, 6), &Device::Cpu).unwrap();
        assert!(roi_align_rotated(&f, &r, 1.0, cfg).is_err(), "batch index out of range");
        let r = Tensor::from_vec(vec![0f32, 2.0, 2.0, -2.0, 2.0, 0.0], (1, 6), &Device::Cpu).unwrap();
        assert!(roi_align_rotated(&f, &r, 1.0, cfg).is_err(), "negative width");
        let r = Tensor::zeros((1, 5), DType::F32, &Device::Cpu).unwrap();
        assert!(roi_align_rotated(&f, &r, 1.0, cfg).is_err(), "5 columns");
    }
}
