//! The training loop: batches from the loader, losses, non-finite step handling, the optimiser
//! step, weight averaging, checkpoints, periodic evaluation, the JSONL metrics log and the
//! training chart. Progress is reported through [`TrainEvent`]s; the trainer never prints.

use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use detector::{DataProvenance, Detector, TrainState, derive_seed, evaluate};
use radiate_io::prepared::PreparedDataset;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rpn_obb::ImageTargets;
use serde_json::json;

use crate::average::WeightAverage;
use crate::checkpoint;
use crate::config::TrainConfig;
use crate::error::{Result, TrainError, write_err};
use crate::loader::{Batch, FrameRef, Loader, LoaderConfig};
use crate::optim::{Gradients, Optimizer};
use crate::parallel::{DEFAULT_BUCKET_ELEMS, GradSync, all_reduce_gradients, average_vars, broadcast_vars};

/// The stream tag of each iteration's sampling randomness (RPN and RoI sampling) in
/// [`derive_seed`].
const TAG_SAMPLING: u64 = 4;

/// What to train.
#[derive(Clone, Debug)]
pub struct TrainJob {
    /// Prepared dataset folders (at least one). Training draws from the train split of every
    /// one; evaluation uses the first one's eval split. They must share grid and classes.
    pub data: Vec<PathBuf>,
    /// A new run, or the continuation of the one in `out`.
    pub start: Start,
    /// Run folder.
    pub out: PathBuf,
    /// Tensor device.
    pub device: Device,
}

/// How a [`TrainJob`] starts.
#[derive(Clone, Debug)]
pub enum Start {
    /// A new run with this resolved config. A folder that already holds a run (a checkpoint or a
    /// metrics log) is refused unless `force`, which deletes that run's files first.
    New {
        /// The config.
        config: Box<TrainConfig>,
        /// Replace a run already in the folder.
        force: bool,
        /// Start from these weights instead of the seeded initialisation: a run folder, a
        /// checkpoint folder or a weights file (as `--checkpoint` takes; a run's best checkpoint,
        /// and its weight average when it kept one). Weights only: the optimiser, the schedule,
        /// the weight average and the iteration count start afresh. The model must have the same
        /// variables and shapes (backbone, head, class count).
        init: Option<PathBuf>,
    },
    /// Continue the run in the folder from its last checkpoint, exactly, with its saved config;
    /// `iterations` changes the run's length (default: the saved config's).
    Resume {
        /// The new total length.
        iterations: Option<usize>,
    },
}

/// The files of a run folder, all of which `Start::New { force: true }` deletes.
const RUN_FILES: [&str; 8] = [
    "checkpoints",
    detector::checkpoint::LAST_FILE,
    detector::checkpoint::BEST_FILE,
    detector::checkpoint::BEST_DIR,
    "metrics.jsonl",
    "training.png",
    "config.toml",
    "summary.json",
];

/// The loss parts and optimiser numbers of one logged step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepLog {
    /// Total loss.
    pub loss: f32,
    /// RPN objectness loss.
    pub rpn_cls: f32,
    /// RPN box regression loss.
    pub rpn_reg: f32,
    /// RoI classification loss.
    pub roi_cls: f32,
    /// RoI box regression loss.
    pub roi_reg: f32,
    /// Learning rate used.
    pub lr: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
}

/// What a run reports as it goes.
#[derive(Clone, Copy, Debug)]
pub enum TrainEvent<'a> {
    /// The loop starts at `iteration` of `total`.
    Started {
        /// First iteration to run (after a resume, the checkpoint's).
        iteration: usize,
        /// The run's length.
        total: usize,
    },
    /// An iteration finished; `log` is set every `run.log_period` iterations and at the end.
    Step {
        /// Iterations completed.
        done: usize,
        /// The logged numbers.
        log: Option<&'a StepLog>,
    },
    /// An iteration's step was skipped (non-finite loss or gradient).
    Skipped {
        /// The iteration.
        iteration: usize,
        /// Why.
        reason: &'a str,
        /// The batch's frames, `sequence/radar_frame`.
        frames: &'a [String],
    },
    /// A periodic evaluation finished.
    Evaluated {
        /// Iterations completed.
        done: usize,
        /// AP at IoU 0.5 (rotated).
        ap50: f64,
        /// AP at IoU 0.50:0.95.
        ap: f64,
        /// Frames evaluated.
        frames: usize,
    },
    /// A checkpoint was written.
    Checkpoint {
        /// Its folder.
        path: &'a Path,
    },
}

/// The outcome of a run.
#[derive(Debug, serde::Serialize)]
pub struct TrainSummary {
    /// Iterations completed in total (including earlier runs when resumed).
    pub iterations: usize,
    /// Iterations run by this invocation.
    pub iterations_this_run: usize,
    /// Wall time of this invocation's training loop, seconds.
    pub train_seconds: f64,
    /// Iterations per second of this invocation.
    pub iterations_per_second: f64,
    /// Steps skipped for non-finite losses or gradients, in total.
    pub skipped_steps: usize,
    /// Last evaluation's AP50, if any ran.
    pub final_ap50: Option<f64>,
    /// Best AP50 and its iteration.
    pub best_ap50: Option<f64>,
    /// The iteration of `best_ap50`.
    pub best_iteration: Option<usize>,
    /// Training frame count.
    pub train_frames: usize,
    /// Evaluation frame count.
    pub eval_frames: usize,
    /// The last checkpoint written.
    pub last_checkpoint: PathBuf,
}

/// At most `max` of `frames`, evenly spaced (all when `max` is 0).
pub fn subsample(frames: &[usize], max: usize) -> Vec<usize> {
    if max == 0 || frames.len() <= max {
        return frames.to_vec();
    }
    (0..max).map(|k| frames[k * frames.len() / max]).collect()
}

/// A run set up and ready to train: data opened, config resolved (from the checkpoint on
/// resume), model and optimiser built and restored.
///
/// Data-parallel ([`Trainer::data_parallel`]): every rank builds the same trainer on its own
/// device with its rank of a [`GradSync`] group. Rank 0 owns the run folder (it alone deletes,
/// truncates and writes: config, metrics, checkpoints, evaluations, the chart); the others read
/// the config and checkpoint it wrote. Each rank trains on its shard of every batch
/// (`data.batch_size` is the global batch, split evenly), gradients are averaged over the ranks
/// before the optimiser step, and the BatchNorm running statistics after it, so all ranks hold
/// the same weights and rank 0's checkpoint resumes every rank exactly.
pub struct Trainer {
    cfg: TrainConfig,
    out: PathBuf,
    datasets: Arc<[Arc<PreparedDataset>]>,
    train_frames: Vec<FrameRef>,
    eval_frames: Vec<usize>,
    crop: (usize, usize),
    det: Detector,
    opt: Optimizer,
    average: Option<WeightAverage>,
    state: TrainState,
    resume_from: Option<PathBuf>,
    /// The data-parallel group (`None`: a single process).
    sync: Option<Box<dyn GradSync>>,
    /// The BatchNorm running statistics (averaged over ranks after each step), by name.
    buffers: Vec<(String, Var)>,
}

impl Trainer {
    /// Opens the data and the run folder, and builds (or, with `Start::Resume`, restores) the
    /// model, optimiser and weight average.
    pub fn new(job: TrainJob) -> Result<Self> {
        Self::build(job, None)
    }

    /// One rank of a data-parallel run: as [`Trainer::new`], with rank 0 of `sync` owning the
    /// run folder, every rank starting from rank 0's weights, and each training on its shard
    /// of every batch. `data.batch_size` must be a multiple of the world size.
    pub fn data_parallel(job: TrainJob, sync: Box<dyn GradSync>) -> Result<Self> {
        Self::build(job, Some(sync))
    }

    fn build(job: TrainJob, sync: Option<Box<dyn GradSync>>) -> Result<Self> {
        let lead = sync.as_ref().is_none_or(|s| s.rank() == 0);
        if lead {
            fs::create_dir_all(&job.out).map_err(write_err(&job.out))?;
        }
        let datasets = open_datasets(&job.data)?;
        let dataset = &datasets[0];
        let provenance = DataProvenance {
            grid: dataset.grid().clone(),
            classes: dataset.classes().to_vec(),
            prepare_config: dataset.sequences().first().map(|s| s.index().config.clone()).unwrap_or_default(),
        };
        // Rank 0 prepares the folder (deletes a forced run, truncates the log on resume) before
        // the other ranks read from it.
        if !lead && let Some(sync) = &sync {
            sync.barrier()?;
        }
        let (cfg, mut state, resume_from) = match &job.start {
            Start::Resume { iterations } => resume(&job.out, *iterations, lead)?,
            Start::New { config, force, init } => {
                let (cfg, mut state, from) = fresh(&job.out, config, *force && lead, &provenance, lead)?;
                state.init_from = init.as_deref().map(init_weights).transpose()?;
                (cfg, state, from)
            }
        };
        state.config_toml = cfg.to_toml_string();
        if lead {
            checkpoint::write_atomic(&job.out.join("config.toml"), state.config_toml.as_bytes())?;
            if let Some(sync) = &sync {
                sync.barrier()?;
            }
        }
        if let Some(sync) = &sync {
            let world = sync.world_size();
            if cfg.data.batch_size % world != 0 {
                return Err(TrainError::Config(format!(
                    "data.batch_size = {}: not a multiple of the {world} data-parallel ranks (each rank trains on an \
                     equal share of the batch)",
                    cfg.data.batch_size
                )));
            }
        }
        if state.data.grid != provenance.grid || state.data.classes != provenance.classes {
            return Err(data_error(&job.data[0], "grid or classes differ from the data this run was trained on"));
        }
        let classes = dataset.classes().len();
        if cfg.head.roi.num_classes != classes {
            return Err(data_error(
                &job.data[0],
                &format!(
                    "head.roi.num_classes = {} but the dataset has {classes} classes {:?}; set head.roi.num_classes",
                    cfg.head.roi.num_classes,
                    dataset.classes()
                ),
            ));
        }
        let mut train_frames = Vec::new();
        for (set, ds) in datasets.iter().enumerate() {
            let frames = ds.split_frames(&cfg.data.train_split, cfg.data.drop_empty_train)?;
            train_frames.extend(frames.into_iter().map(|index| FrameRef { set, index }));
        }
        let eval_all = dataset.split_frames(&cfg.data.eval_split, cfg.data.drop_empty_eval).ok();
        let eval_frames = eval_all.map(|f| subsample(&f, cfg.run.eval_max_frames)).unwrap_or_default();
        let grid = dataset.grid();
        let crop = cfg.data.crop.unwrap_or((grid.width as usize, grid.height as usize));
        if crop.0 > grid.width as usize || crop.1 > grid.height as usize {
            return Err(TrainError::Config(format!(
                "data.crop = ({}, {}): larger than the {}x{} frames of {}",
                crop.0,
                crop.1,
                grid.width,
                grid.height,
                job.data[0].display()
            )));
        }

        let det = Detector::new(&cfg.model(), state.seed, &job.device)?;
        if let (Some(file), None) = (&state.init_from, &resume_from) {
            // Warm start: every variable of the new model from the file (a missing name or
            // another shape is an error), before the optimiser sees them.
            let mut varmap = det.varmap.clone();
            varmap.load(file).map_err(|e| TrainError::Checkpoint {
                path: file.clone(),
                reason: format!(
                    "--init: these weights do not fit the configured model ({e}); the backbone, head and class count \
                     must match the run that wrote them"
                ),
            })?;
        }
        let mut opt = Optimizer::new(det.trainable(), cfg.solver.clone(), cfg.run.iterations);
        if let Some(dir) = &resume_from {
            let mut varmap = det.varmap.clone();
            let model = dir.join(detector::checkpoint::MODEL_FILE);
            varmap.load(&model).map_err(|e| checkpoint_error(&model, e))?;
            let optimizer = dir.join(detector::checkpoint::OPTIMIZER_FILE);
            opt.load(&optimizer).map_err(|e| checkpoint_error(&optimizer, e))?;
        }
        let buffers = batch_norm_statistics(&det);
        if let Some(sync) = &sync {
            broadcast_vars(sync.as_ref(), opt.params(), 0)?;
            broadcast_vars(sync.as_ref(), &buffers, 0)?;
        }
        let average = match (&resume_from, state.average_count) {
            (Some(dir), Some(count)) => {
                let path = dir.join(detector::checkpoint::AVERAGE_FILE);
                Some(WeightAverage::load(&path, count).map_err(|e| checkpoint_error(&path, e))?)
            }
            _ => cfg.run.average_from.map(|_| WeightAverage::default()),
        };
        Ok(Self {
            cfg,
            out: job.out,
            datasets: datasets.into(),
            train_frames,
            eval_frames,
            crop,
            det,
            opt,
            average,
            state,
            resume_from,
            sync,
            buffers,
        })
    }

    /// `(rank, world size)`; `(0, 1)` for a single process.
    fn shard(&self) -> (usize, usize) {
        self.sync.as_ref().map_or((0, 1), |s| (s.rank(), s.world_size()))
    }

    /// The resolved config of the run.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// The model being trained.
    pub fn detector(&self) -> &Detector {
        &self.det
    }

    /// Trains to `run.iterations`, reporting through `on_event`.
    pub fn run(mut self, on_event: &mut dyn FnMut(TrainEvent<'_>)) -> Result<TrainSummary> {
        let loader_cfg = LoaderConfig {
            batch_size: self.cfg.data.batch_size,
            crop: self.crop,
            augment: self.cfg.augment.clone(),
            seed: self.state.seed,
            workers: self.cfg.data.workers,
            shard: self.shard(),
        };
        let lead = self.shard().0 == 0;
        let start_iteration = self.state.iteration;
        let train_count = self.train_frames.len();
        let frames = std::mem::take(&mut self.train_frames);
        let mut loader = Loader::start(Arc::clone(&self.datasets), frames, loader_cfg, start_iteration);
        let log_path = self.out.join("metrics.jsonl");
        // Only rank 0 writes the run folder.
        let mut log = if lead {
            Some(OpenOptions::new().create(true).append(true).open(&log_path).map_err(write_err(&log_path))?)
        } else {
            None
        };

        let total = self.cfg.run.iterations;
        on_event(TrainEvent::Started { iteration: start_iteration, total });
        let started = Instant::now();
        let mut consecutive_bad = 0usize;
        let mut last_checkpoint = self.resume_from.clone().unwrap_or_default();
        let mut final_ap50 = None;
        while self.state.iteration < total {
            let it = self.state.iteration;
            let batch = loader.next_batch()?;
            let outcome = self.step(&batch, it)?;
            if let Some(sync) = &self.sync {
                average_vars(sync.as_ref(), &self.buffers)?;
            }
            self.state.iteration += 1;
            self.update_average()?;
            let mut line = None;
            match outcome {
                Err(reason) => {
                    self.state.skipped_steps += 1;
                    consecutive_bad += 1;
                    let names: Vec<String> = batch.frames.iter().map(|f| f.name(&self.datasets)).collect();
                    write_line(
                        log.as_mut(),
                        &log_path,
                        &json!({ "iteration": it, "skipped": reason, "frames": names }),
                    )?;
                    on_event(TrainEvent::Skipped { iteration: it, reason: &reason, frames: &names });
                    if consecutive_bad >= self.cfg.run.max_consecutive_nonfinite {
                        return Err(TrainError::NonFinite { count: consecutive_bad, iteration: it, reason });
                    }
                }
                Ok(step) => {
                    consecutive_bad = 0;
                    if it % self.cfg.run.log_period == 0 || self.state.iteration == total {
                        let elapsed = started.elapsed().as_secs_f64();
                        let rate = (self.state.iteration - start_iteration) as f64 / elapsed.max(1e-9);
                        write_line(log.as_mut(), &log_path, &step.to_json(it, rate, elapsed))?;
                        line = Some(step.log);
                    }
                }
            }
            on_event(TrainEvent::Step { done: self.state.iteration, log: line.as_ref() });
            let at_end = self.state.iteration == total;
            let eval_now = !self.eval_frames.is_empty()
                && ((at_end && self.cfg.run.final_eval)
                    || (self.cfg.run.eval_period > 0 && self.state.iteration % self.cfg.run.eval_period == 0));
            if (at_end || self.state.iteration % self.cfg.run.checkpoint_period == 0 || eval_now)
                && let Some(log) = log.as_mut()
            {
                if eval_now {
                    let ap50 = self.evaluate(log, &log_path, on_event)?;
                    final_ap50 = Some(ap50);
                }
                last_checkpoint =
                    checkpoint::save(&self.out, &self.det.varmap, &self.opt, self.average.as_ref(), &self.state)?;
                on_event(TrainEvent::Checkpoint { path: &last_checkpoint });
                if eval_now && self.state.best_iteration == Some(self.state.iteration) {
                    checkpoint::mark_best(&self.out, &last_checkpoint)?;
                }
                log.flush().map_err(write_err(&log_path))?;
                plot_metrics(&self.out)?;
            }
        }
        drop(loader);
        if !lead {
            // The checkpoint rank 0 wrote last.
            let dir = format!("iter_{:07}", self.state.iteration);
            last_checkpoint = self.out.join("checkpoints").join(dir);
        }
        let train_seconds = started.elapsed().as_secs_f64();
        let ran = self.state.iteration - start_iteration;
        Ok(TrainSummary {
            iterations: self.state.iteration,
            iterations_this_run: ran,
            train_seconds,
            iterations_per_second: ran as f64 / train_seconds.max(1e-9),
            skipped_steps: self.state.skipped_steps,
            final_ap50,
            best_ap50: self.state.best_ap50,
            best_iteration: self.state.best_iteration,
            train_frames: train_count,
            eval_frames: self.eval_frames.len(),
            last_checkpoint,
        })
    }

    /// One iteration's forward, backward and optimiser step; `Ok(Err(reason))` when the step
    /// was skipped for a non-finite loss or gradient.
    fn step(&mut self, batch: &Batch, it: usize) -> Result<std::result::Result<Step, String>> {
        let det = &self.det;
        let images = batch.targets.len();
        let (radar, bev) = det.inputs(&batch.radar, &batch.bev, images, batch.height, batch.width)?;
        let targets: Vec<ImageTargets> =
            batch.targets.iter().map(|(b, c)| ImageTargets { boxes: b.clone(), classes: c.clone() }).collect();
        // Rank r of n samples from stream `it n + r` (a single process: `it`).
        let (rank, world) = self.shard();
        let stream = (it * world + rank) as u64;
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(self.state.seed, TAG_SAMPLING, stream));
        let losses = det.loss(&radar, bev.as_ref(), &targets, &mut rng)?;
        let (rpn_fg, roi_fg) = (losses.stats.rpn.fg, losses.stats.roi.fg);
        // The loss parts: this process's, or their mean over the ranks (the global batch's),
        // which also makes every rank take the same skip decision.
        let (loss, parts, rpn_fg, roi_fg) = match &self.sync {
            None => {
                let loss = losses.total.to_scalar::<f32>()?;
                let parts = [&losses.rpn_cls, &losses.rpn_reg, &losses.roi_cls, &losses.roi_reg]
                    .map(|t| t.to_scalar::<f32>().unwrap_or(f32::NAN));
                (loss, parts, rpn_fg, roi_fg)
            }
            Some(sync) => {
                let dev = losses.total.device();
                let counts = Tensor::new(&[rpn_fg as f32, roi_fg as f32], dev)?;
                let parts = [&losses.total, &losses.rpn_cls, &losses.rpn_reg, &losses.roi_cls, &losses.roi_reg];
                let local = Tensor::cat(&[Tensor::stack(&parts, 0)?.to_dtype(candle_core::DType::F32)?, counts], 0)?;
                let v = sync.all_reduce_sum(&local)?.to_vec1::<f32>()?;
                let mean = |k: usize| v[k] / world as f32;
                (mean(0), [mean(1), mean(2), mean(3), mean(4)], v[5].round() as usize, v[6].round() as usize)
            }
        };
        if !loss.is_finite() {
            return Ok(Err(format!("non-finite loss {loss}")));
        }
        let grads = losses.total.backward()?;
        let grads = match &self.sync {
            None => self.opt.gradients(&grads)?,
            Some(sync) => {
                let local = self.opt.collect(&grads);
                Gradients::new(all_reduce_gradients(sync.as_ref(), self.opt.params(), local, DEFAULT_BUCKET_ELEMS)?)?
            }
        };
        if !grads.norm.is_finite() {
            return Ok(Err(format!("non-finite gradient norm {}", grads.norm)));
        }
        let s = self.opt.apply(grads, it)?;
        let log = StepLog {
            loss,
            rpn_cls: parts[0],
            rpn_reg: parts[1],
            roi_cls: parts[2],
            roi_reg: parts[3],
            lr: s.lr,
            grad_norm: s.grad_norm,
        };
        Ok(Ok(Step { log, rpn_fg, roi_fg }))
    }

    /// Adds the current weights to the average when `run.average_from` says so.
    fn update_average(&mut self) -> Result<()> {
        if let (Some(avg), Some(from)) = (self.average.as_mut(), self.cfg.run.average_from) {
            let done = self.state.iteration;
            if done >= from && (done - from) % self.cfg.run.average_period == 0 {
                avg.update(&self.det.varmap)?;
            }
        }
        Ok(())
    }

    /// Evaluates on the eval frames, logs the result and tracks the best AP50.
    fn evaluate(&mut self, log: &mut File, log_path: &Path, on_event: &mut dyn FnMut(TrainEvent<'_>)) -> Result<f64> {
        let dataset = &self.datasets[0];
        let inference = evaluate::infer(&self.det, dataset, &self.eval_frames, self.cfg.data.batch_size)?;
        let ev = evaluate::evaluate(dataset, &inference, self.cfg.data.drop_empty_eval)?;
        let ap50 = ev.ap50();
        let done = self.state.iteration;
        let frames = self.eval_frames.len();
        let eval = json!({ "stats": ev.overall.stats, "ap50": ap50, "frames": frames, "fps": inference.fps });
        write_line(Some(log), log_path, &json!({ "iteration": done, "eval": eval }))?;
        on_event(TrainEvent::Evaluated { done, ap50, ap: ev.overall.stats[0], frames });
        if self.state.best_ap50.is_none_or(|b| ap50 > b) {
            self.state.best_ap50 = Some(ap50);
            self.state.best_iteration = Some(done);
        }
        Ok(ap50)
    }
}

/// One finished step: what is logged and the sampling counts.
struct Step {
    log: StepLog,
    rpn_fg: usize,
    roi_fg: usize,
}

impl Step {
    /// The metrics.jsonl line of iteration `it`.
    fn to_json(&self, it: usize, iterations_per_second: f64, elapsed_s: f64) -> serde_json::Value {
        let l = &self.log;
        json!({
            "iteration": it, "loss": l.loss, "rpn_cls": l.rpn_cls, "rpn_reg": l.rpn_reg,
            "roi_cls": l.roi_cls, "roi_reg": l.roi_reg, "lr": l.lr, "grad_norm": l.grad_norm,
            "rpn_fg": self.rpn_fg, "roi_fg": self.roi_fg,
            "iterations_per_second": iterations_per_second,
            "elapsed_s": elapsed_s,
        })
    }
}

/// Opens every `--data` and checks that they share grid and classes.
fn open_datasets(dirs: &[PathBuf]) -> Result<Vec<Arc<PreparedDataset>>> {
    let Some(first_dir) = dirs.first() else {
        return Err(TrainError::Config("no prepared dataset given".into()));
    };
    let mut datasets = Vec::with_capacity(dirs.len());
    for dir in dirs {
        datasets.push(Arc::new(PreparedDataset::open(dir)?));
    }
    let first = &datasets[0];
    for (dir, other) in dirs.iter().zip(&datasets).skip(1) {
        if other.grid() != first.grid() || other.classes() != first.classes() {
            return Err(data_error(
                dir,
                &format!(
                    "grid or classes {:?} differ from the first --data {} ({:?}); every --data must be prepared with \
                     the same grid and class map",
                    other.classes(),
                    first_dir.display(),
                    first.classes()
                ),
            ));
        }
    }
    Ok(datasets)
}

/// The BatchNorm running statistics of a model (its non-trainable variables), by name.
fn batch_norm_statistics(det: &Detector) -> Vec<(String, Var)> {
    let data = det.varmap.data().lock().expect("VarMap lock poisoned");
    let mut vars: Vec<(String, Var)> = data
        .iter()
        .filter(|(name, _)| name.ends_with(".running_mean") || name.ends_with(".running_var"))
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// The state of a run resumed from its last checkpoint, with its saved config (only the length
/// may change); with `lead` (rank 0 or a single process) the metrics log is cut back to the
/// checkpoint, so a resumed log has no duplicate or orphaned rows.
fn resume(out: &Path, iterations: Option<usize>, lead: bool) -> Result<(TrainConfig, TrainState, Option<PathBuf>)> {
    let dir = detector::checkpoint::last(out).map_err(|e| TrainError::Run {
        path: out.to_path_buf(),
        reason: format!("--resume needs a run with a checkpoint: {e}"),
    })?;
    let state = detector::checkpoint::read_state(&dir)?;
    let mut cfg = TrainConfig::from_toml_str(&state.config_toml)
        .map_err(|e| TrainError::Run { path: dir.clone(), reason: format!("saved config: {e}") })?;
    cfg.run.iterations = iterations.unwrap_or(cfg.run.iterations).max(state.iteration);
    if lead {
        truncate_metrics(&out.join("metrics.jsonl"), state.iteration)?;
    }
    Ok((cfg, state, Some(dir)))
}

/// Keeps the lines of `RUN/metrics.jsonl` that belong to the first `done` iterations: steps
/// (and skipped steps) of iterations `< done`, evaluations after `<= done` of them.
fn truncate_metrics(path: &Path, done: usize) -> Result<()> {
    let Ok(text) = fs::read_to_string(path) else { return Ok(()) };
    let mut kept = String::with_capacity(text.len());
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else { continue };
        let Some(it) = v.get("iteration").and_then(|i| i.as_u64()) else { continue };
        let belongs = if v.get("eval").is_some() { it as usize <= done } else { (it as usize) < done };
        if belongs {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    if kept.len() != text.len() {
        checkpoint::write_atomic(path, kept.as_bytes())?;
    }
    Ok(())
}

/// The state of a new run. With `lead` (rank 0 or a single process), a folder that holds a
/// run's files is refused, unless `force`, which deletes them first; the other ranks only
/// build the state (rank 0 has prepared the folder).
fn fresh(
    out: &Path,
    config: &TrainConfig,
    force: bool,
    provenance: &DataProvenance,
    lead: bool,
) -> Result<(TrainConfig, TrainState, Option<PathBuf>)> {
    let present: Vec<&str> = RUN_FILES.iter().copied().filter(|f| lead && out.join(f).exists()).collect();
    if !present.is_empty() {
        if !force {
            return Err(TrainError::Run {
                path: out.to_path_buf(),
                reason: format!(
                    "already holds a run ({}); pass --resume to continue it, --force to replace it, or choose another \
                     --out",
                    present.join(", ")
                ),
            });
        }
        for name in present {
            let path = out.join(name);
            let removed = if path.is_dir() { fs::remove_dir_all(&path) } else { fs::remove_file(&path) };
            removed.map_err(write_err(&path))?;
        }
    }
    let cfg = config.clone();
    let state = TrainState {
        iteration: 0,
        seed: cfg.run.seed,
        skipped_steps: 0,
        best_ap50: None,
        best_iteration: None,
        config_toml: cfg.to_toml_string(),
        data: provenance.clone(),
        average_count: None,
        init_from: None,
    };
    Ok((cfg, state, None))
}

/// The weights file `--init PATH` names (see [`Start::New`]).
fn init_weights(path: &Path) -> Result<PathBuf> {
    let dir = detector::checkpoint::resolve(path)?;
    let file = detector::checkpoint::weights_file(&dir);
    if !file.is_file() {
        return Err(TrainError::Checkpoint {
            path: file,
            reason: "--init: no weights file in this checkpoint folder".into(),
        });
    }
    Ok(file)
}

fn data_error(path: &Path, reason: &str) -> TrainError {
    TrainError::Data { path: path.to_path_buf(), reason: reason.to_string() }
}

fn checkpoint_error(path: &Path, e: candle_core::Error) -> TrainError {
    TrainError::Checkpoint { path: path.to_path_buf(), reason: e.to_string() }
}

/// Appends a metrics line (`None`: a rank other than 0, which writes nothing).
fn write_line(log: Option<&mut File>, path: &Path, value: &serde_json::Value) -> Result<()> {
    match log {
        Some(log) => writeln!(log, "{value}").map_err(write_err(path)),
        None => Ok(()),
    }
}

/// Draws `RUN/training.png` from `RUN/metrics.jsonl`: the loss parts above, AP50 below.
pub fn plot_metrics(run: &Path) -> Result<()> {
    let log_path = run.join("metrics.jsonl");
    let text = fs::read_to_string(&log_path).map_err(write_err(&log_path))?;
    let names = ["loss", "rpn_cls", "rpn_reg", "roi_cls", "roi_reg"];
    let mut loss: Vec<Vec<(f64, f64)>> = vec![Vec::new(); names.len()];
    let mut ap = Vec::new();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else { continue };
        let Some(it) = v.get("iteration").and_then(|x| x.as_f64()) else { continue };
        if let Some(a) = v.pointer("/eval/ap50").and_then(|x| x.as_f64()) {
            ap.push((it, a));
        }
        for (k, name) in names.iter().enumerate() {
            if let Some(x) = v.get(*name).and_then(|x| x.as_f64()) {
                loss[k].push((it, x));
            }
        }
    }
    let losses = names.iter().zip(loss).map(|(n, p)| (n.to_string(), p)).collect();
    let path = run.join("training.png");
    render::training_chart(losses, ap)
        .save_png(&path)
        .map_err(|source| TrainError::Write { path: path.clone(), source })
}
