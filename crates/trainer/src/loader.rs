//! Background batch loading from memory-mapped prepared datasets (one or several, e.g. a clean
//! set and its foggy copy): epoch shuffles, augmentation and batching on worker threads,
//! delivered in iteration order.
//!
//! Everything random about iteration `i` (which frames, which flips, scale and crop) is derived
//! from `(seed, i)` and the frame's position in the batch alone, so a resumed run sees exactly
//! the batches an uninterrupted one would, whatever the number of workers, and a data-parallel
//! rank can build just its shard of the batch: rank `r` of `n` takes positions
//! `r B/n .. (r+1) B/n` of the global batch of `B` frames, each augmented exactly as a single
//! process would augment it.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use coco_eval::obb::Obb;
use detector::derive_seed;
use radiate_io::prepared::{PreparedDataset, PreparedError};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::augment::{AugmentConfig, Sample, augment};
use crate::error::TrainError;

/// One training batch, channel-planar u8 planes.
#[derive(Clone, Debug)]
pub struct Batch {
    /// Iteration this batch belongs to.
    pub iteration: usize,
    /// Width and height of every image.
    pub width: usize,
    pub height: usize,
    /// Radar planes, (B, H, W).
    pub radar: Vec<u8>,
    /// BEV planes, (B, 3, H, W).
    pub bev: Vec<u8>,
    /// Boxes and classes per image.
    pub targets: Vec<(Vec<Obb>, Vec<u32>)>,
    /// The frames it was built from.
    pub frames: Vec<FrameRef>,
}

/// One training frame: dataset `set` (the position of its `--data`) and its flat index there.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct FrameRef {
    pub set: usize,
    pub index: usize,
}

impl FrameRef {
    /// `sequence/radar_frame` of this frame, prefixed with `#set:` when it is not the first set.
    pub fn name(&self, datasets: &[Arc<PreparedDataset>]) -> String {
        let meta = datasets[self.set].frame(self.index).meta;
        let prefix = if self.set == 0 { String::new() } else { format!("#{}:", self.set) };
        format!("{prefix}{}/{:06}", meta.sequence, meta.radar_frame)
    }
}

/// Settings of a [`Loader`].
#[derive(Clone, Debug)]
pub struct LoaderConfig {
    /// Images per global batch (the paper: 4), over all data-parallel ranks.
    pub batch_size: usize,
    /// This rank's shard: `(rank, world_size)`; `(0, 1)` is the whole batch. `batch_size` must
    /// be a multiple of `world_size` (the trainer checks).
    pub shard: (usize, usize),
    /// Output crop size (width, height) in prepared pixels.
    pub crop: (usize, usize),
    /// Augmentation.
    pub augment: AugmentConfig,
    /// Run seed.
    pub seed: u64,
    /// Worker threads.
    pub workers: usize,
}

/// A deterministic stream of batches from iteration `start` on.
pub struct Loader {
    receivers: Vec<Receiver<Result<Batch, PreparedError>>>,
    handles: Vec<JoinHandle<()>>,
    next: usize,
    start: usize,
}

/// The stream tag of the epoch shuffles in [`derive_seed`].
const TAG_EPOCH: u64 = 1;
/// The stream tag of augmentation.
const TAG_AUGMENT: u64 = 2;

/// Builds this rank's shard of the batch of `iteration` (used by the workers, and directly by
/// tests). Every dataset shares one grid (checked by the caller).
/// Each frame's record is checked against its checksum first (an error names the file and the
/// frame; docs/BENCHMARKS.md measures the cost against a training step).
pub fn make_batch(
    datasets: &[Arc<PreparedDataset>],
    frames: &[FrameRef],
    cfg: &LoaderConfig,
    iteration: usize,
) -> Result<Batch, PreparedError> {
    let (cw, ch) = cfg.crop;
    let grid = datasets[0].grid();
    let (w, h) = (grid.width as usize, grid.height as usize);
    let b = cfg.batch_size;
    let (rank, world) = cfg.shard;
    let per_rank = b / world.max(1);
    let mut batch = Batch {
        iteration,
        width: cw,
        height: ch,
        radar: Vec::with_capacity(per_rank * cw * ch),
        bev: Vec::with_capacity(3 * per_rank * cw * ch),
        targets: Vec::with_capacity(per_rank),
        frames: Vec::with_capacity(per_rank),
    };
    // Epoch `e` visits `frames` in an order shuffled by (seed, e); cache the current epoch's.
    let mut cached: Option<(usize, Vec<FrameRef>)> = None;
    for k in rank * per_rank..(rank + 1) * per_rank {
        let pos = iteration * b + k;
        // Each position of the stream has its own augmentation draws.
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(cfg.seed, TAG_AUGMENT, pos as u64));
        let epoch = pos / frames.len();
        if cached.as_ref().map(|c| c.0) != Some(epoch) {
            let mut order = frames.to_vec();
            order.shuffle(&mut ChaCha8Rng::seed_from_u64(derive_seed(cfg.seed, TAG_EPOCH, epoch as u64)));
            cached = Some((epoch, order));
        }
        let frame = cached.as_ref().map_or(frames[0], |c| c.1[pos % frames.len()]);
        datasets[frame.set].verify_frame(frame.index)?;
        let view = datasets[frame.set].frame(frame.index);
        let (boxes, classes) = frame_targets(view.meta);
        let sample = Sample { width: w, height: h, radar: view.radar.into(), bev: view.bev.into(), boxes, classes };
        let out = augment(&sample, cw, ch, &cfg.augment, &mut rng);
        batch.radar.extend_from_slice(&out.radar);
        batch.bev.extend_from_slice(&out.bev);
        batch.targets.push((out.boxes, out.classes));
        batch.frames.push(frame);
    }
    Ok(batch)
}

/// A prepared frame's boxes (as [`Obb`]) and class ids.
pub fn frame_targets(meta: &radiate_io::prepared::FrameMeta) -> (Vec<Obb>, Vec<u32>) {
    let boxes = meta
        .objects
        .iter()
        .map(|o| Obb { cx: o.cx as f32, cy: o.cy as f32, w: o.w as f32, h: o.h as f32, angle: o.angle as f32 })
        .collect();
    let classes = meta.objects.iter().map(|o| o.class_id).collect();
    (boxes, classes)
}

impl Loader {
    /// Starts `cfg.workers` threads producing batches for iterations `start..`. `frames` (not
    /// empty) point into `datasets`, which share one grid.
    pub fn start(
        datasets: Arc<[Arc<PreparedDataset>]>,
        frames: Vec<FrameRef>,
        cfg: LoaderConfig,
        start: usize,
    ) -> Self {
        assert!(!frames.is_empty(), "Loader::start needs at least one frame");
        let workers = cfg.workers.max(1);
        let frames = Arc::new(frames);
        let mut receivers = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        for k in 0..workers {
            let (tx, rx): (SyncSender<Result<Batch, PreparedError>>, Receiver<_>) = sync_channel(2);
            let datasets = Arc::clone(&datasets);
            let frames = Arc::clone(&frames);
            let cfg = cfg.clone();
            handles.push(std::thread::spawn(move || {
                let mut it = start + k;
                loop {
                    let batch = make_batch(&datasets, &frames, &cfg, it);
                    let failed = batch.is_err();
                    if tx.send(batch).is_err() || failed {
                        return;
                    }
                    it += workers;
                }
            }));
            receivers.push(rx);
        }
        Self { receivers, handles, next: start, start }
    }

    /// The batch of the next iteration; the error a worker met, or why it stopped.
    pub fn next_batch(&mut self) -> Result<Batch, TrainError> {
        let worker = (self.next - self.start) % self.receivers.len();
        match self.receivers[worker].recv() {
            Ok(Ok(batch)) => {
                debug_assert_eq!(batch.iteration, self.next);
                self.next += 1;
                Ok(batch)
            }
            Ok(Err(e)) => Err(TrainError::Prepared(e)),
            // The worker is gone without an error: it panicked; say with what.
            Err(_) => {
                let reason = match self.handles.get_mut(worker).map(|h| std::mem::replace(h, std::thread::spawn(|| {})))
                {
                    Some(handle) => match handle.join() {
                        Err(panic) => panic
                            .downcast_ref::<String>()
                            .cloned()
                            .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                            .unwrap_or_else(|| "a worker thread panicked".into()),
                        Ok(()) => "a worker thread exited".into(),
                    },
                    None => "a worker thread exited".into(),
                };
                Err(TrainError::Loader(reason))
            }
        }
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        // Closing the channels makes every worker's next send fail, so it returns.
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}
