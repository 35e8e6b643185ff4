//! Activation recomputation (gradient checkpointing; Chen et al. 2016, "Training Deep Nets with
//! Sublinear Memory Cost"): a unit's forward runs without keeping its graph, and its backward
//! runs the forward again, with a graph, to get the gradients. Only the unit's input is kept
//! between forward and backward, instead of every intermediate map.
//!
//! Candle has no checkpointing, so [`checkpoint`] wraps a unit in a custom op on
//! `(x, params)`, where `params` is the concatenation of the unit's trainable tensors (a graph
//! op, so the gradient that the custom op's backward returns for it flows on to every weight).
//! The forward inside the op updates BatchNorm's running statistics once; the recomputation in
//! backward uses the same batch statistics (the same input) and does not update them again
//! ([`recomputing`]). CPU only: on other devices the unit runs as usual.

use std::cell::Cell;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, Device, Layout, Result, Shape, Tensor, Var};

/// A unit whose training forward can be recomputed.
pub trait Recomputable: Send + Sync {
    /// The training-mode forward, `(B, C_in, H, W) -> (B, C_out, H, W)`.
    fn forward_train(&self, x: &Tensor) -> Result<Tensor>;
    /// The unit's trainable tensors (the variables its forward reads), in a fixed order.
    fn params(&self) -> Vec<Tensor>;
}

thread_local! {
    static RECOMPUTING: Cell<bool> = const { Cell::new(false) };
}

/// Whether the current thread is recomputing a forward for a backward pass (BatchNorm then
/// leaves its running statistics alone).
pub fn recomputing() -> bool {
    RECOMPUTING.with(Cell::get)
}

/// Sets [`recomputing`] for its lifetime.
struct RecomputeGuard(bool);

impl RecomputeGuard {
    fn enter() -> Self {
        Self(RECOMPUTING.with(|r| r.replace(true)))
    }
}

impl Drop for RecomputeGuard {
    fn drop(&mut self) {
        RECOMPUTING.with(|r| r.set(self.0));
    }
}

/// `unit.forward_train(x)` with recomputation in backward (CPU; elsewhere the plain forward).
/// x: (B, C_in, H, W). Returns the unit's output.
pub fn checkpoint<U: Recomputable + Clone + 'static>(unit: &U, x: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() || x.dtype() != candle_core::DType::F32 {
        return unit.forward_train(x);
    }
    let params = unit.params();
    let flat = params.iter().map(|p| p.flatten_all()).collect::<Result<Vec<_>>>()?;
    let flat = Tensor::cat(&flat, 0)?;
    x.contiguous()?.apply_op2(&flat, Checkpoint { unit: Box::new(unit.clone()), params })
}

struct Checkpoint {
    unit: Box<dyn Recomputable>,
    params: Vec<Tensor>,
}

impl CustomOp2 for Checkpoint {
    fn name(&self) -> &'static str {
        "recompute-checkpoint"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, _s2: &CpuStorage, _l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let data = match s1 {
            CpuStorage::F32(v) => v.as_slice(),
            other => candle_core::bail!("recompute: expected f32 input, got {:?}", other.dtype()),
        };
        let Some((start, end)) = l1.contiguous_offsets() else {
            candle_core::bail!("recompute: input is not contiguous")
        };
        let x = Tensor::from_slice(&data[start..end], l1.shape(), &Device::Cpu)?;
        // The graph of this forward is dropped with `y`: nothing but the input is kept.
        let y = self.unit.forward_train(&x)?;
        let shape = y.shape().clone();
        Ok((CpuStorage::F32(y.flatten_all()?.to_vec1::<f32>()?), shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        _flat: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let x = Var::from_tensor(&x.detach())?;
        let grads = {
            let _guard = RecomputeGuard::enter();
            let y = self.unit.forward_train(x.as_tensor())?;
            (y * grad_res.detach())?.sum_all()?.backward()?
        };
        let dx = match grads.get(x.as_tensor()) {
            Some(g) => g.clone(),
            None => x.as_tensor().zeros_like()?,
        };
        let mut parts = Vec::with_capacity(self.params.len());
        for p in &self.params {
            parts.push(match grads.get(p) {
                Some(g) => g.flatten_all()?,
                None => Tensor::zeros(p.elem_count(), p.dtype(), p.device())?,
            });
        }
        Ok((Some(dx), Some(Tensor::cat(&parts, 0)?)))
    }
}
