//! Data-parallel training: the gradient-synchronisation trait ([`GradSync`]: all-reduce,
//! broadcast, barrier), its in-process implementation ([`LocalGroup`]: ranks as threads, for
//! tests and CPU runs), its NCCL implementation ([`NcclSync`], `cuda` feature: one process per
//! GPU) and the collective steps of a data-parallel iteration built on the trait: the bucketed
//! gradient all-reduce, the initial weight broadcast and the BatchNorm statistics average.
//!
//! Every rank runs the same model on its own shard of the batch; after the backward pass the
//! gradients are averaged over the ranks (summed in buckets, then divided by the world size),
//! so every rank takes the same optimiser step and the weights stay identical. With a loss that
//! is a mean over equally many samples per rank, this is the step one process would take on
//! the whole batch (`tests/data_parallel.rs` shows it). docs/TRAINING.md ("Data-parallel
//! training") explains the BatchNorm choice.

use std::sync::{Arc, Condvar, Mutex};

use candle_core::{DType, Tensor, Var};

use crate::error::{Result, TrainError};

/// The collectives data-parallel training needs. Every rank calls the same collectives in the
/// same order with tensors of the same shapes; each call returns once all ranks have joined it.
/// Tensors are f32 on the rank's device.
pub trait GradSync {
    /// This rank, `0..world_size()`.
    fn rank(&self) -> usize;
    /// The number of ranks.
    fn world_size(&self) -> usize;
    /// The element-wise sum over all ranks of `t` (any shape, the same on every rank). Every
    /// rank receives the same values, bit for bit.
    fn all_reduce_sum(&self, t: &Tensor) -> Result<Tensor>;
    /// Rank `root`'s `t` (same shape on every rank), on every rank.
    fn broadcast(&self, t: &Tensor, root: usize) -> Result<Tensor>;
    /// Returns once every rank has called it.
    fn barrier(&self) -> Result<()>;
}

/// Gradients summed per bucket of at most this many f32 values (25 MiB, PyTorch DDP's
/// default `bucket_cap_mb`): few large collectives instead of one per parameter, without
/// concatenating the whole model at once.
pub const DEFAULT_BUCKET_ELEMS: usize = 25 * 1024 * 1024 / 4;

/// Averages one step's gradients (in `params` order, `None`: no gradient on this rank) over
/// all ranks, in buckets of at most `bucket_elems` values (a larger parameter is a bucket of
/// its own). A parameter that has a gradient on any rank gets one on every rank (zeros where
/// it had none); one that has none anywhere stays `None`, as in a single process.
pub fn all_reduce_gradients(
    sync: &dyn GradSync,
    params: &[(String, Var)],
    grads: Vec<Option<Tensor>>,
    bucket_elems: usize,
) -> Result<Vec<Option<Tensor>>> {
    if grads.len() != params.len() {
        return Err(parallel_error(sync, format!("{} gradients for {} parameters", grads.len(), params.len())));
    }
    // One rank still runs the collectives (a sum over one rank), so a 1-GPU run exercises the
    // same path as N.
    let n = sync.world_size();
    let Some((_, first)) = params.first() else { return Ok(grads) };
    let device = first.device();
    // Which parameters have a gradient on some rank.
    let mask: Vec<f32> = grads.iter().map(|g| if g.is_some() { 1.0 } else { 0.0 }).collect();
    let mask = sync.all_reduce_sum(&Tensor::from_vec(mask, params.len(), device)?)?.to_vec1::<f32>()?;
    let mut out: Vec<Option<Tensor>> = vec![None; params.len()];
    let mut bucket: Vec<(usize, Tensor)> = Vec::new();
    let mut bucket_len = 0usize;
    let scale = 1.0 / n as f64;
    let flush = |bucket: &mut Vec<(usize, Tensor)>, out: &mut Vec<Option<Tensor>>| -> Result<()> {
        if bucket.is_empty() {
            return Ok(());
        }
        let flat: Vec<&Tensor> = bucket.iter().map(|(_, t)| t).collect();
        let summed = sync.all_reduce_sum(&Tensor::cat(&flat, 0)?)?.affine(scale, 0.0)?;
        let mut offset = 0;
        for (k, t) in bucket.drain(..) {
            let len = t.elem_count();
            out[k] = Some(summed.narrow(0, offset, len)?.reshape(params[k].1.shape())?);
            offset += len;
        }
        Ok(())
    };
    for (k, g) in grads.into_iter().enumerate() {
        if mask[k] == 0.0 {
            continue;
        }
        let var = &params[k].1;
        let g = match g {
            Some(g) => g.to_dtype(DType::F32)?.flatten_all()?,
            None => Tensor::zeros(var.elem_count(), DType::F32, var.device())?,
        };
        if bucket_len > 0 && bucket_len + g.elem_count() > bucket_elems {
            flush(&mut bucket, &mut out)?;
            bucket_len = 0;
        }
        bucket_len += g.elem_count();
        bucket.push((k, g));
    }
    flush(&mut bucket, &mut out)?;
    Ok(out)
}

/// Sets every variable to rank `root`'s value (the initial weights and BatchNorm statistics,
/// so that ranks start from the same model however their weights were made).
pub fn broadcast_vars(sync: &dyn GradSync, vars: &[(String, Var)], root: usize) -> Result<()> {
    for (_, var) in vars {
        let value = sync.broadcast(&var.as_tensor().to_dtype(DType::F32)?, root)?;
        var.set(&value.to_dtype(var.dtype())?)?;
    }
    Ok(())
}

/// Replaces every variable by its mean over the ranks (the BatchNorm running statistics after
/// each step, which each rank updates from its own shard): all ranks then hold the same model,
/// so rank 0's checkpoint is every rank's state and a resume is exact. One collective.
pub fn average_vars(sync: &dyn GradSync, vars: &[(String, Var)]) -> Result<()> {
    let n = sync.world_size();
    if vars.is_empty() {
        return Ok(());
    }
    let flat: Vec<Tensor> = vars
        .iter()
        .map(|(_, v)| v.as_tensor().to_dtype(DType::F32)?.flatten_all())
        .collect::<candle_core::Result<_>>()?;
    let mean = sync.all_reduce_sum(&Tensor::cat(&flat, 0)?)?.affine(1.0 / n as f64, 0.0)?;
    let mut offset = 0;
    for (_, var) in vars {
        let len = var.elem_count();
        var.set(&mean.narrow(0, offset, len)?.reshape(var.shape())?.to_dtype(var.dtype())?)?;
        offset += len;
    }
    Ok(())
}

fn parallel_error(sync: &dyn GradSync, reason: String) -> TrainError {
    TrainError::Parallel { rank: sync.rank(), reason }
}

/// An in-process group of ranks (threads), for tests and CPU data-parallel runs: the
/// collectives exchange host copies through shared memory. Sums are taken in rank order on
/// every rank, so all ranks receive identical bits. A rank that is dropped aborts the group:
/// ranks waiting in (or later entering) a collective get an error instead of waiting forever.
pub struct LocalGroup;

impl LocalGroup {
    /// `world_size` ranks, one per thread that will use it (rank `k` at index `k`).
    #[allow(clippy::new_ret_no_self)]
    pub fn new(world_size: usize) -> Vec<LocalSync> {
        let shared = Arc::new(Shared {
            world_size,
            round: Mutex::new(Round {
                arrived: 0,
                generation: 0,
                slots: vec![None; world_size],
                result: Arc::new(Vec::new()),
                aborted: None,
            }),
            wake: Condvar::new(),
        });
        (0..world_size).map(|rank| LocalSync { shared: Arc::clone(&shared), rank }).collect()
    }
}

/// One rank of a [`LocalGroup`].
pub struct LocalSync {
    shared: Arc<Shared>,
    rank: usize,
}

struct Shared {
    world_size: usize,
    round: Mutex<Round>,
    wake: Condvar,
}

/// The collective in progress: what each rank has contributed, and the last completed one's
/// contributions (kept until every rank has read them, i.e. joined the next round).
struct Round {
    arrived: usize,
    generation: u64,
    slots: Vec<Option<Vec<f32>>>,
    result: Arc<Vec<Vec<f32>>>,
    aborted: Option<String>,
}

impl LocalSync {
    /// Every rank's `data` once all have contributed.
    fn gather(&self, data: Vec<f32>) -> Result<Arc<Vec<Vec<f32>>>> {
        let err = |reason: String| TrainError::Parallel { rank: self.rank, reason };
        let mut round = self.shared.round.lock().map_err(|_| err("the group's lock is poisoned".into()))?;
        if let Some(why) = &round.aborted {
            return Err(err(why.clone()));
        }
        round.slots[self.rank] = Some(data);
        round.arrived += 1;
        if round.arrived == self.shared.world_size {
            let all: Vec<Vec<f32>> = round.slots.iter_mut().map(|s| s.take().unwrap_or_default()).collect();
            round.result = Arc::new(all);
            round.arrived = 0;
            round.generation += 1;
            self.shared.wake.notify_all();
            return Ok(Arc::clone(&round.result));
        }
        let generation = round.generation;
        while round.generation == generation {
            if let Some(why) = &round.aborted {
                return Err(err(why.clone()));
            }
            round = self.shared.wake.wait(round).map_err(|_| err("the group's lock is poisoned".into()))?;
        }
        Ok(Arc::clone(&round.result))
    }

    fn host(t: &Tensor) -> Result<Vec<f32>> {
        Ok(t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?)
    }

    fn check_lengths(&self, all: &[Vec<f32>], len: usize, what: &str) -> Result<()> {
        match all.iter().position(|v| v.len() != len) {
            Some(k) => Err(TrainError::Parallel {
                rank: self.rank,
                reason: format!("{what}: rank {k} sent {} values, this rank {len}", all[k].len()),
            }),
            None => Ok(()),
        }
    }
}

impl GradSync for LocalSync {
    fn rank(&self) -> usize {
        self.rank
    }

    fn world_size(&self) -> usize {
        self.shared.world_size
    }

    fn all_reduce_sum(&self, t: &Tensor) -> Result<Tensor> {
        let data = Self::host(t)?;
        let len = data.len();
        let all = self.gather(data)?;
        self.check_lengths(&all, len, "all-reduce")?;
        let mut sum = all[0].clone();
        for other in &all[1..] {
            for (s, x) in sum.iter_mut().zip(other) {
                *s += x;
            }
        }
        Ok(Tensor::from_vec(sum, t.shape(), t.device())?)
    }

    fn broadcast(&self, t: &Tensor, root: usize) -> Result<Tensor> {
        if root >= self.shared.world_size {
            return Err(TrainError::Parallel { rank: self.rank, reason: format!("broadcast from rank {root}") });
        }
        let data = Self::host(t)?;
        let len = data.len();
        let all = self.gather(data)?;
        self.check_lengths(&all, len, "broadcast")?;
        Ok(Tensor::from_vec(all[root].clone(), t.shape(), t.device())?)
    }

    fn barrier(&self) -> Result<()> {
        self.gather(Vec::new()).map(|_| ())
    }
}

impl Drop for LocalSync {
    fn drop(&mut self) {
        if let Ok(mut round) = self.shared.round.lock() {
            round.aborted.get_or_insert_with(|| format!("rank {} left the group", self.rank));
            self.shared.wake.notify_all();
        }
    }
}

#[cfg(feature = "cuda")]
pub use nccl::NcclSync;

#[cfg(feature = "cuda")]
mod nccl {
    //! The NCCL implementation (through cudarc's bindings, as Candle's multi-process examples
    //! use it): one process per GPU, each with its own communicator on its device's stream.

    use std::path::Path;
    use std::time::{Duration, Instant};

    use candle_core::backend::BackendStorage;
    use candle_core::cuda_backend::cudarc::nccl::{Comm, Id, ReduceOp};
    use candle_core::{CpuStorage, CudaStorage, CustomOp1, DType, Device, Layout, Shape, Tensor};

    use super::GradSync;
    use crate::error::{Result, TrainError};

    /// How long a rank waits for rank 0's NCCL id file.
    const ID_WAIT: Duration = Duration::from_secs(120);

    /// One rank of an NCCL communicator on a CUDA device.
    pub struct NcclSync {
        comm: Comm,
        device: Device,
        rank: usize,
        world_size: usize,
    }

    impl NcclSync {
        /// Joins the communicator of `world_size` ranks on `device` (a CUDA device). Rank 0
        /// creates the NCCL unique id and writes it to `id_file` (atomically); the other ranks
        /// wait for that file (at most two minutes). The launcher gives every rank the same,
        /// fresh path.
        pub fn new(device: &Device, rank: usize, world_size: usize, id_file: &Path) -> Result<Self> {
            let err = |reason: String| TrainError::Parallel { rank, reason };
            let Device::Cuda(cuda) = device else {
                return Err(err(format!("NCCL needs a CUDA device, got {device:?}")));
            };
            let id = if rank == 0 {
                let id = Id::new().map_err(|e| err(format!("ncclGetUniqueId: {e:?}")))?;
                let bytes: Vec<u8> = id.internal().iter().map(|&c| c as u8).collect();
                let tmp = id_file.with_extension("tmp");
                std::fs::write(&tmp, &bytes)
                    .and_then(|_| std::fs::rename(&tmp, id_file))
                    .map_err(|e| err(format!("{}: {e}", id_file.display())))?;
                id
            } else {
                let started = Instant::now();
                let bytes = loop {
                    match std::fs::read(id_file) {
                        Ok(b) if b.len() == 128 => break b,
                        _ if started.elapsed() > ID_WAIT => {
                            return Err(err(format!(
                                "{}: rank 0's NCCL id did not appear within {} s",
                                id_file.display(),
                                ID_WAIT.as_secs()
                            )));
                        }
                        _ => std::thread::sleep(Duration::from_millis(50)),
                    }
                };
                let mut internal = [0 as std::ffi::c_char; 128];
                for (d, s) in internal.iter_mut().zip(&bytes) {
                    *d = *s as std::ffi::c_char;
                }
                Id::uninit(internal)
            };
            let comm = Comm::from_rank(cuda.cuda_stream(), rank, world_size, id)
                .map_err(|e| err(format!("ncclCommInitRank ({world_size} ranks): {e:?}")))?;
            Ok(Self { comm, device: device.clone(), rank, world_size })
        }

        fn err(&self, reason: String) -> TrainError {
            TrainError::Parallel { rank: self.rank, reason }
        }
    }

    /// The collective as a Candle op: the input's device buffer in, a new buffer out.
    struct Collective<'a> {
        comm: &'a Comm,
        /// `None`: all-reduce sum; `Some(root)`: broadcast from `root`.
        broadcast_root: Option<usize>,
    }

    impl CustomOp1 for Collective<'_> {
        fn name(&self) -> &'static str {
            "nccl-collective"
        }

        fn cpu_fwd(&self, _: &CpuStorage, _: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
            candle_core::bail!("NCCL collectives need CUDA tensors")
        }

        fn cuda_fwd(&self, storage: &CudaStorage, layout: &Layout) -> candle_core::Result<(CudaStorage, Shape)> {
            let Some((start, end)) = layout.contiguous_offsets() else {
                candle_core::bail!("NCCL collectives need contiguous tensors")
            };
            let dev = storage.device().clone();
            let src = storage.as_cuda_slice::<f32>()?.slice(start..end);
            // SAFETY: every element is written by the collective before it is read.
            let mut dst = unsafe { dev.alloc::<f32>(end - start) }?;
            let status = match self.broadcast_root {
                None => self.comm.all_reduce(&src, &mut dst, &ReduceOp::Sum),
                Some(root) => self.comm.broadcast(Some(&src), &mut dst, root as i32),
            };
            status.map_err(|e| candle_core::Error::Msg(format!("NCCL: {e:?}")))?;
            Ok((CudaStorage::wrap_cuda_slice(dst, dev), layout.shape().clone()))
        }
    }

    impl NcclSync {
        fn run(&self, t: &Tensor, broadcast_root: Option<usize>) -> Result<Tensor> {
            let t = t.to_dtype(DType::F32)?.contiguous()?;
            t.apply_op1_no_bwd(&Collective { comm: &self.comm, broadcast_root }).map_err(|e| self.err(format!("{e}")))
        }
    }

    impl GradSync for NcclSync {
        fn rank(&self) -> usize {
            self.rank
        }

        fn world_size(&self) -> usize {
            self.world_size
        }

        fn all_reduce_sum(&self, t: &Tensor) -> Result<Tensor> {
            self.run(t, None)
        }

        fn broadcast(&self, t: &Tensor, root: usize) -> Result<Tensor> {
            if root >= self.world_size {
                return Err(self.err(format!("broadcast from rank {root}")));
            }
            self.run(t, Some(root))
        }

        fn barrier(&self) -> Result<()> {
            // A one-value all-reduce, read back: returns when every rank has reached it.
            let one = Tensor::ones(1, DType::F32, &self.device)?;
            self.run(&one, None)?.to_vec1::<f32>()?;
            Ok(())
        }
    }
}
