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
//!
//! By default the first forward also keeps the products of the unit's 1x1 convolutions (most of
//! its FLOPs, two or three maps of a dozen it would keep without recomputation), and the
//! recomputation replays them ([`tensor_ops::replayed_matmul`]) instead of multiplying again:
//! it reruns only the BatchNorms, depthwise convolutions and element-wise ops. With
//! `keep_products = false` (`backbone.recompute_products = true`) every product is recomputed
//! too, for the least memory.

use std::cell::{Cell, RefCell};
use std::collections::VecDeque;
use std::sync::Mutex;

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

/// What the 1x1 convolutions of the current thread do with their products.
enum Tape {
    /// A checkpointed unit's first forward: keep every product, in order.
    Keep(Vec<Tensor>),
    /// Its recomputation: take the kept products back, in the same order.
    Replay(VecDeque<Tensor>),
}

thread_local! {
    static TAPE: RefCell<Option<Tape>> = const { RefCell::new(None) };
    static REPLAYED: Cell<usize> = const { Cell::new(0) };
}

/// How many kept products the recomputations of the current thread have replayed so far (a
/// diagnostic: tests check with it that the products are replayed, not recomputed).
pub fn replayed_products() -> usize {
    REPLAYED.with(Cell::get)
}

/// Called by each 1x1 convolution with its product `(B, C_out, H*W)`: kept when the current
/// thread runs a checkpointed unit's first forward with products kept; otherwise nothing.
pub(crate) fn keep_product(product: &Tensor) {
    TAPE.with(|t| {
        if let Some(Tape::Keep(kept)) = &mut *t.borrow_mut() {
            kept.push(product.detach());
        }
    });
}

/// The next kept product, when the current thread is replaying a unit's products; `None` when
/// it is not. An error when a replay runs out (the unit's forward took another path).
pub(crate) fn kept_product() -> Result<Option<Tensor>> {
    TAPE.with(|t| match &mut *t.borrow_mut() {
        Some(Tape::Replay(kept)) => match kept.pop_front() {
            Some(p) => {
                REPLAYED.with(|n| n.set(n.get() + 1));
                Ok(Some(p))
            }
            None => candle_core::bail!("recompute: the recomputation asked for more products than its forward kept"),
        },
        _ => Ok(None),
    })
}

/// Installs a [`Tape`] on the current thread until [`TapeGuard::finish`] or drop (an error on
/// the way), then restores the previous one.
struct TapeGuard {
    /// The tape to restore; `None` once restored.
    previous: Option<Option<Tape>>,
}

impl TapeGuard {
    fn enter(tape: Option<Tape>) -> Self {
        Self { previous: Some(TAPE.with(|t| t.replace(tape))) }
    }

    /// Restores the previous tape, returning the one this guard installed.
    fn finish(mut self) -> Option<Tape> {
        let previous = self.previous.take().flatten();
        TAPE.with(|t| t.replace(previous))
    }
}

impl Drop for TapeGuard {
    fn drop(&mut self) {
        if let Some(previous) = self.previous.take() {
            TAPE.with(|t| t.replace(previous));
        }
    }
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
/// With `keep_products` the 1x1 convolutions' products are kept from the forward and replayed
/// in backward; without, they are recomputed too. x: (B, C_in, H, W). Returns the unit's output.
pub fn checkpoint<U: Recomputable + Clone + 'static>(unit: &U, x: &Tensor, keep_products: bool) -> Result<Tensor> {
    if !x.device().is_cpu() || x.dtype() != candle_core::DType::F32 {
        return unit.forward_train(x);
    }
    let params = unit.params();
    let flat = params.iter().map(|p| p.flatten_all()).collect::<Result<Vec<_>>>()?;
    let flat = Tensor::cat(&flat, 0)?;
    let op = Checkpoint { unit: Box::new(unit.clone()), params, keep_products, products: Mutex::new(Vec::new()) };
    x.contiguous()?.apply_op2(&flat, op)
}

struct Checkpoint {
    unit: Box<dyn Recomputable>,
    params: Vec<Tensor>,
    keep_products: bool,
    /// The products the forward kept (empty without `keep_products`).
    products: Mutex<Vec<Tensor>>,
}

impl Checkpoint {
    /// The kept products, locked.
    fn products(&self) -> Result<std::sync::MutexGuard<'_, Vec<Tensor>>> {
        self.products
            .lock()
            .map_err(|_| candle_core::Error::Msg("recompute: the kept products' lock is poisoned".into()))
    }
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
        // The graph of this forward is dropped with `y`: nothing but the input (and the
        // products, when kept) is kept.
        let tape = TapeGuard::enter(self.keep_products.then(|| Tape::Keep(Vec::new())));
        let y = self.unit.forward_train(&x)?;
        if let Some(Tape::Keep(kept)) = tape.finish() {
            *self.products()? = kept;
        }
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
        let kept = self.products()?.clone();
        let replay = (!kept.is_empty()).then(|| Tape::Replay(kept.into()));
        let grads = {
            let _guard = RecomputeGuard::enter();
            let tape = TapeGuard::enter(replay);
            let y = self.unit.forward_train(x.as_tensor())?;
            if let Some(Tape::Replay(left)) = tape.finish()
                && !left.is_empty()
            {
                candle_core::bail!("recompute: the recomputation left {} kept products unused", left.len());
            }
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
