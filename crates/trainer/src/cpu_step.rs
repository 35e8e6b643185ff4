//! The optimiser's CPU fast path: the SGD and AdamW updates as in-place Candle ops over the f32
//! buffers of weights and state (rayon-parallel chunks, no temporaries), and the gradient norm
//! summed on the host. Per element these are the same f32 operations in the same order as the
//! generic tensor-op update in `optim.rs`, so both paths give bit-identical weights (tested
//! there); the tensor-op chain allocates a temporary per op and is 3x slower on CPU (the
//! `optim_step` example, docs/BENCHMARKS.md).

use candle_core::{CpuStorage, DType, InplaceOp2, InplaceOp3, Layout, Storage, Tensor};
use rayon::prelude::*;

/// Elements per parallel chunk: large enough that rayon's overhead vanishes, small enough that
/// the 1x1-conv weights of the paper preset (up to 1M elements) spread over all cores.
const CHUNK: usize = 1 << 15;

/// Whether `t` can take the fast path: an f32 tensor on the CPU.
pub(crate) fn applies(t: &Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == DType::F32
}

/// The f32 elements of a contiguous CPU storage.
fn slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> candle_core::Result<&'a [f32]> {
    let Some((start, end)) = l.contiguous_offsets() else { candle_core::bail!("{what}: not contiguous") };
    Ok(&s.as_slice::<f32>()?[start..end])
}

/// The mutable f32 elements of a contiguous CPU storage.
fn slice_mut<'a>(s: &'a mut CpuStorage, l: &Layout, what: &str) -> candle_core::Result<&'a mut [f32]> {
    let Some((start, end)) = l.contiguous_offsets() else { candle_core::bail!("{what}: not contiguous") };
    match s {
        CpuStorage::F32(v) => Ok(&mut v[start..end]),
        _ => candle_core::bail!("{what}: expected f32"),
    }
}

/// The sum of squares of a CPU f32 tensor, accumulated in f64 in element order (what Candle's
/// `to_dtype(F64)?.sqr()?.sum_all()` computes, without the f64 copy).
pub(crate) fn sum_of_squares(t: &Tensor) -> candle_core::Result<f64> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(cpu) = &*storage else { candle_core::bail!("sum_of_squares: not a CPU tensor") };
    Ok(slice(cpu, layout, "gradient")?.iter().map(|&x| f64::from(x) * f64::from(x)).sum())
}

/// SGD's momentum update in place of the buffer `v`, from the gradient and the weights:
/// `d = g clip + wd w`; `v = d` on a fresh buffer, else `v = mu v + d` (PyTorch's SGD).
pub(crate) struct SgdMomentum {
    pub clip: f32,
    pub wd: f32,
    pub mu: f32,
    pub fresh: bool,
}

impl InplaceOp3 for SgdMomentum {
    fn name(&self) -> &'static str {
        "sgd-momentum"
    }

    fn cpu_fwd(
        &self,
        v: &mut CpuStorage,
        lv: &Layout,
        g: &CpuStorage,
        lg: &Layout,
        w: &CpuStorage,
        lw: &Layout,
    ) -> candle_core::Result<()> {
        let (v, g, w) = (slice_mut(v, lv, "momentum")?, slice(g, lg, "gradient")?, slice(w, lw, "weight")?);
        let Self { clip, wd, mu, fresh } = *self;
        v.par_chunks_mut(CHUNK).zip(g.par_chunks(CHUNK)).zip(w.par_chunks(CHUNK)).for_each(|((v, g), w)| {
            for ((v, &g), &w) in v.iter_mut().zip(g).zip(w) {
                let d = g * clip + wd * w;
                *v = if fresh { d } else { mu * *v + d };
            }
        });
        Ok(())
    }
}

/// `w -= lr v` in place of the weights (SGD's step).
pub(crate) struct SgdStep {
    pub lr: f32,
}

impl InplaceOp2 for SgdStep {
    fn name(&self) -> &'static str {
        "sgd-step"
    }

    fn cpu_fwd(&self, w: &mut CpuStorage, lw: &Layout, v: &CpuStorage, lv: &Layout) -> candle_core::Result<()> {
        let (w, v) = (slice_mut(w, lw, "weight")?, slice(v, lv, "momentum")?);
        let lr = self.lr;
        w.par_chunks_mut(CHUNK).zip(v.par_chunks(CHUNK)).for_each(|(w, v)| {
            for (w, &v) in w.iter_mut().zip(v) {
                *w -= lr * v;
            }
        });
        Ok(())
    }
}

/// One of AdamW's moment updates in place: `m = b m + (1 - b) (g clip)` (`square: false`) or
/// `v = b v + (1 - b) (g clip) (g clip)` (`square: true`).
pub(crate) struct AdamMoment {
    pub clip: f32,
    pub beta: f32,
    pub square: bool,
}

impl InplaceOp2 for AdamMoment {
    fn name(&self) -> &'static str {
        "adamw-moment"
    }

    fn cpu_fwd(&self, m: &mut CpuStorage, lm: &Layout, g: &CpuStorage, lg: &Layout) -> candle_core::Result<()> {
        let (m, g) = (slice_mut(m, lm, "moment")?, slice(g, lg, "gradient")?);
        let Self { clip, beta, square } = *self;
        m.par_chunks_mut(CHUNK).zip(g.par_chunks(CHUNK)).for_each(|(m, g)| {
            for (m, &g) in m.iter_mut().zip(g) {
                let g = g * clip;
                *m = if square { beta * *m + (1.0 - beta) * g * g } else { beta * *m + (1.0 - beta) * g };
            }
        });
        Ok(())
    }
}

/// AdamW's weight step in place: `w = w decay - step_size m / (sqrt(v) / sqrt_c2 + eps)`.
pub(crate) struct AdamStep {
    pub decay: f32,
    pub step_size: f32,
    pub sqrt_c2: f32,
    pub eps: f32,
}

impl InplaceOp3 for AdamStep {
    fn name(&self) -> &'static str {
        "adamw-step"
    }

    fn cpu_fwd(
        &self,
        w: &mut CpuStorage,
        lw: &Layout,
        m: &CpuStorage,
        lm: &Layout,
        v: &CpuStorage,
        lv: &Layout,
    ) -> candle_core::Result<()> {
        let (w, m, v) = (slice_mut(w, lw, "weight")?, slice(m, lm, "moment")?, slice(v, lv, "moment")?);
        let Self { decay, step_size, sqrt_c2, eps } = *self;
        w.par_chunks_mut(CHUNK).zip(m.par_chunks(CHUNK)).zip(v.par_chunks(CHUNK)).for_each(|((w, m), v)| {
            for ((w, &m), &v) in w.iter_mut().zip(m).zip(v) {
                *w = *w * decay - step_size * m / (v.sqrt() / sqrt_c2 + eps);
            }
        });
        Ok(())
    }
}
