//! The optimisers (SGD with momentum, the paper's; AdamW as an option), weight decay kept off
//! BatchNorm and biases, the warm-up + step or cosine LR schedule, and gradient clipping: what
//! candle-nn's `SGD` lacks (it has no momentum, weight decay, schedule or clipping). The
//! optimiser implements `candle_nn::Optimizer`, so any Candle training loop can use it.

use std::collections::HashMap;
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use serde::{Deserialize, Serialize};

use crate::cpu_step;

/// Optimiser and schedule settings. Defaults: the paper (SGD, LR 0.02, batch 4) and detectron2's
/// solver defaults where the paper is silent (momentum 0.9, weight decay 1e-4, linear warm-up
/// from 0.001 over 1000 iterations, step decay by 0.1).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SolverConfig {
    /// The update rule: `sgd` (the paper) or `adamw`.
    #[serde(default)]
    pub optimizer: OptimizerKind,
    /// Base learning rate (the paper: 0.02).
    #[serde(default = "default_lr")]
    pub base_lr: f64,
    /// Momentum (detectron2 SOLVER.MOMENTUM 0.9); `sgd` only.
    #[serde(default = "default_momentum")]
    pub momentum: f64,
    /// AdamW's moment decay rates (beta1, beta2) (PyTorch `torch.optim.AdamW` defaults 0.9,
    /// 0.999); `adamw` only.
    #[serde(default = "default_betas")]
    pub betas: (f64, f64),
    /// AdamW's denominator epsilon (PyTorch default 1e-8); `adamw` only.
    #[serde(default = "default_eps")]
    pub eps: f64,
    /// Weight decay on weights of rank >= 2 (detectron2 SOLVER.WEIGHT_DECAY 1e-4). BatchNorm
    /// parameters and biases (rank 1) get none. SGD adds it to the gradient (L2, as PyTorch's
    /// SGD); AdamW applies it to the weight, decoupled (`w -= lr wd w`).
    #[serde(default = "default_weight_decay")]
    pub weight_decay: f64,
    /// Linear warm-up length in iterations (detectron2 SOLVER.WARMUP_ITERS 1000).
    #[serde(default = "default_warmup_iters")]
    pub warmup_iters: usize,
    /// LR factor at iteration 0 of the warm-up (detectron2 SOLVER.WARMUP_FACTOR 0.001).
    #[serde(default = "default_warmup_factor")]
    pub warmup_factor: f64,
    /// How the LR decays after the warm-up: `step` (detectron2 WarmupMultiStepLR, the
    /// default) or `cosine` (detectron2 WarmupCosineLR, to 0 at the run's last iteration).
    #[serde(default)]
    pub schedule: LrSchedule,
    /// Iterations at which the LR is multiplied by `gamma` (detectron2 SOLVER.STEPS); `step`
    /// schedule only.
    #[serde(default)]
    pub steps: Vec<usize>,
    /// Step-decay factor (detectron2 SOLVER.GAMMA 0.1).
    #[serde(default = "default_gamma")]
    pub gamma: f64,
    /// Clip the global L2 norm of all gradients to this value; `None` disables clipping
    /// (detectron2 CLIP_GRADIENTS is off by default; radfuse defaults to 10 for robustness).
    #[serde(default = "default_clip")]
    pub clip_grad_norm: Option<f64>,
}

/// The update rule.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq, Eq)]
pub enum OptimizerKind {
    /// SGD with momentum, PyTorch semantics (the paper: "SGD optimizer").
    #[default]
    #[serde(rename = "sgd")]
    Sgd,
    /// AdamW (Loshchilov and Hutter), PyTorch `torch.optim.AdamW` semantics with bias
    /// correction: converges faster in short from-scratch CPU runs (docs/TRAINING.md).
    #[serde(rename = "adamw")]
    AdamW,
}

/// The LR decay after the warm-up (detectron2 SOLVER.LR_SCHEDULER_NAME).
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// Multiply by `gamma` at each of `steps` (WarmupMultiStepLR).
    #[default]
    Step,
    /// `0.5 (1 + cos(pi i / max_iter))`, reaching 0 at the last iteration (WarmupCosineLR with
    /// SOLVER.BASE_LR_END 0). Adapts to any `--iterations`.
    Cosine,
}

fn default_lr() -> f64 {
    0.02
}
fn default_momentum() -> f64 {
    0.9
}
fn default_betas() -> (f64, f64) {
    (0.9, 0.999)
}
fn default_eps() -> f64 {
    1e-8
}
fn default_weight_decay() -> f64 {
    1e-4
}
fn default_warmup_iters() -> usize {
    1000
}
fn default_warmup_factor() -> f64 {
    0.001
}
fn default_gamma() -> f64 {
    0.1
}
fn default_clip() -> Option<f64> {
    Some(10.0)
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            optimizer: OptimizerKind::Sgd,
            base_lr: default_lr(),
            momentum: default_momentum(),
            betas: default_betas(),
            eps: default_eps(),
            weight_decay: default_weight_decay(),
            warmup_iters: default_warmup_iters(),
            warmup_factor: default_warmup_factor(),
            schedule: LrSchedule::Step,
            steps: Vec::new(),
            gamma: default_gamma(),
            clip_grad_norm: default_clip(),
        }
    }
}

impl SolverConfig {
    /// Checks every value (finite, in range); the error names the key.
    pub fn validate(&self) -> Result<(), crate::error::TrainError> {
        let bad = |key: &str, value: String, expected: &str| {
            Err(crate::error::TrainError::Config(format!("solver.{key} = {value}: expected {expected}")))
        };
        if !(self.base_lr > 0.0 && self.base_lr <= 10.0) {
            return bad("base_lr", self.base_lr.to_string(), "a learning rate in (0, 10]");
        }
        if !(0.0..1.0).contains(&self.momentum) {
            return bad("momentum", self.momentum.to_string(), "a number in [0, 1)");
        }
        let (b1, b2) = self.betas;
        if !((0.0..1.0).contains(&b1) && (0.0..1.0).contains(&b2)) {
            return bad("betas", format!("[{b1}, {b2}]"), "two numbers in [0, 1)");
        }
        if !(self.eps > 0.0 && self.eps <= 1.0) {
            return bad("eps", self.eps.to_string(), "a number in (0, 1]");
        }
        if !(0.0..=1.0).contains(&self.weight_decay) {
            return bad("weight_decay", self.weight_decay.to_string(), "a number in [0, 1]");
        }
        if !(self.warmup_factor > 0.0 && self.warmup_factor <= 1.0) {
            return bad("warmup_factor", self.warmup_factor.to_string(), "a factor in (0, 1]");
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return bad("gamma", self.gamma.to_string(), "a factor in (0, 1]");
        }
        if let Some(c) = self.clip_grad_norm
            && !(c > 0.0 && c.is_finite())
        {
            return bad("clip_grad_norm", c.to_string(), "a positive finite norm (or no key to disable clipping)");
        }
        if self.steps.windows(2).any(|w| w[0] > w[1]) {
            return bad("steps", format!("{:?}", self.steps), "iterations in increasing order");
        }
        Ok(())
    }

    /// Learning rate at `iteration` (0-based) of a run of `max_iter` iterations: detectron2's
    /// linear warm-up times the decay, `gamma^(number of steps <= i)` for `step` and
    /// `0.5 (1 + cos(pi i / max_iter))` for `cosine`.
    pub fn lr_at(&self, iteration: usize, max_iter: usize) -> f64 {
        let warmup = if iteration >= self.warmup_iters || self.warmup_iters == 0 {
            1.0
        } else {
            let alpha = iteration as f64 / self.warmup_iters as f64;
            self.warmup_factor * (1.0 - alpha) + alpha
        };
        let decay = match self.schedule {
            LrSchedule::Step => {
                let decays = self.steps.iter().filter(|&&s| s <= iteration).count();
                self.gamma.powi(decays as i32)
            }
            LrSchedule::Cosine => {
                let t = (iteration as f64 / max_iter.max(1) as f64).min(1.0);
                0.5 * (1.0 + (std::f64::consts::PI * t).cos())
            }
        };
        self.base_lr * warmup * decay
    }
}

/// What one optimiser step did.
#[derive(Clone, Copy, Debug)]
pub struct StepStats {
    /// Global L2 norm of the gradients before clipping.
    pub grad_norm: f64,
    /// Learning rate used.
    pub lr: f64,
}

/// The optimiser of [`SolverConfig::optimizer`]. SGD: PyTorch semantics (`v = mu v + g`,
/// `w -= lr v`, no dampening), weight decay added to the gradient of rank >= 2 parameters.
/// AdamW: PyTorch semantics (`m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
/// `w -= lr wd w + lr m_hat / (sqrt(v_hat) + eps)` with bias-corrected moments), decay on rank
/// >= 2 parameters only.
///
/// Gradients, state and weights stay on the parameters' device: on CUDA the update is a short
/// chain of Candle element-wise ops per parameter (Candle's own kernels), and the only value read
/// back per step is the global gradient norm (one `f64`), which clipping and the caller's
/// non-finite check need. f32 parameters on the CPU are updated in place by fused parallel loops
/// (`cpu_step`), which skip the chain's temporaries. Both round as the former host loop did (same
/// f32 operations in the same order), so their results are bit-identical to it and to each other
/// (tested below); docs/BENCHMARKS.md compares the step times.
pub struct Optimizer {
    /// Trainable variables by name, in name order (deterministic iteration).
    params: Vec<(String, Var)>,
    /// State buffers by key, created on first use: SGD `NAME` (momentum); AdamW `m.NAME` and
    /// `v.NAME` (moments). Each has its parameter's shape, dtype and device.
    state: HashMap<String, Tensor>,
    cfg: SolverConfig,
    /// The run's length (the cosine schedule's end).
    max_iter: usize,
    /// AdamW updates taken so far (skipped non-finite steps do not count); saved as
    /// [`ADAM_STEPS`].
    adam_steps: u64,
    /// Steps taken through `candle_nn::Optimizer::step` (its schedule position).
    trait_steps: usize,
    /// A learning rate set through `candle_nn::Optimizer::set_learning_rate`, replacing the
    /// schedule.
    fixed_lr: Option<f64>,
    /// Whether f32 parameters on the CPU take the in-place fast path ([`cpu_step`]); off only
    /// in the test that checks both paths agree.
    cpu_fast_path: bool,
}

/// The `candle_nn::Optimizer` config of [`Optimizer`]: the solver settings and the run length
/// (the cosine schedule's end).
#[derive(Clone, Debug, PartialEq)]
pub struct OptimizerConfig {
    /// Update rule, LR schedule, weight decay, clipping.
    pub solver: SolverConfig,
    /// The run's length in steps.
    pub max_iter: usize,
}

/// One step's gradients, on the parameters' device, in the optimiser's parameter order
/// (`None`: no gradient), with their global L2 norm.
pub struct Gradients {
    values: Vec<Option<Tensor>>,
    /// Global L2 norm of all of them, before clipping (summed in f64).
    pub norm: f64,
}

impl Gradients {
    /// Gradients in an optimiser's parameter order ([`Optimizer::params`]); computes the norm
    /// on their device and reads back that one scalar.
    pub fn new(values: Vec<Option<Tensor>>) -> candle_core::Result<Self> {
        if values.iter().flatten().all(cpu_step::applies) {
            // On the CPU: each tensor's sum of squares on the host, in parallel over tensors,
            // added in parameter order (the same sums as the device path below, without f64
            // copies of every gradient).
            use rayon::prelude::*;
            let present: Vec<&Tensor> = values.iter().flatten().collect();
            let sums: Vec<f64> =
                present.par_iter().map(|g| cpu_step::sum_of_squares(g)).collect::<candle_core::Result<_>>()?;
            let norm = sums.iter().fold(0.0, |acc, s| acc + s).sqrt();
            return Ok(Self { values, norm });
        }
        let squares: Vec<Tensor> = values
            .iter()
            .flatten()
            .map(|g| g.to_dtype(DType::F64)?.sqr()?.sum_all())
            .collect::<candle_core::Result<_>>()?;
        let norm =
            if squares.is_empty() { 0.0 } else { Tensor::stack(&squares, 0)?.sum_all()?.to_scalar::<f64>()?.sqrt() };
        Ok(Self { values, norm })
    }

    /// The gradient tensors, in parameter order.
    pub fn values(&self) -> &[Option<Tensor>] {
        &self.values
    }
}

/// One parameter's update on the CPU, in place of the weights and state buffers
/// ([`cpu_step`]): the same arithmetic as the tensor-op chain of [`Optimizer::apply`] (`adam_steps` already counts this step).
fn cpu_update(
    cfg: &SolverConfig,
    adam_steps: u64,
    state: &mut HashMap<String, Tensor>,
    name: &str,
    w: &Tensor,
    g: &Tensor,
    (clip, lr): (f32, f64),
) -> candle_core::Result<()> {
    let wd = if w.rank() >= 2 { cfg.weight_decay as f32 } else { 0.0 };
    let lr32 = lr as f32;
    match cfg.optimizer {
        OptimizerKind::Sgd => {
            let mu = cfg.momentum as f32;
            let fresh = mu == 0.0 || !state.contains_key(name);
            let v = state_buffer(state, name.to_string(), w)?;
            v.inplace_op3(g, w, &cpu_step::SgdMomentum { clip, wd, mu, fresh })?;
            w.inplace_op2(v, &cpu_step::SgdStep { lr: lr32 })?;
        }
        OptimizerKind::AdamW => {
            let (b1, b2) = (cfg.betas.0 as f32, cfg.betas.1 as f32);
            let t = adam_steps as i32;
            let c1 = 1.0 - cfg.betas.0.powi(t);
            let sqrt_c2 = (1.0 - cfg.betas.1.powi(t)).sqrt() as f32;
            let step = cpu_step::AdamStep {
                decay: 1.0 - lr32 * wd,
                step_size: (lr / c1) as f32,
                sqrt_c2,
                eps: cfg.eps as f32,
            };
            let m = state_buffer(state, format!("m.{name}"), w)?.clone();
            let v = state_buffer(state, format!("v.{name}"), w)?.clone();
            m.inplace_op2(g, &cpu_step::AdamMoment { clip, beta: b1, square: false })?;
            v.inplace_op2(g, &cpu_step::AdamMoment { clip, beta: b2, square: true })?;
            w.inplace_op3(&m, &v, &step)?;
        }
    }
    Ok(())
}

/// The state buffer `key`, created as zeros shaped like `w` on first use.
fn state_buffer<'a>(
    state: &'a mut HashMap<String, Tensor>,
    key: String,
    w: &Tensor,
) -> candle_core::Result<&'a Tensor> {
    Ok(match state.entry(key) {
        std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
        std::collections::hash_map::Entry::Vacant(e) => e.insert(w.zeros_like()?),
    })
}

/// State key of AdamW's update count.
const ADAM_STEPS: &str = "__adamw_steps";

/// `x * factor` for an f32 `factor` (passed through f64 exactly, so Candle's `affine` multiplies
/// by the same f32 the host loop used).
fn scale(x: &Tensor, factor: f32) -> candle_core::Result<Tensor> {
    x.affine(f64::from(factor), 0.0)
}

impl Optimizer {
    /// Optimises `params` (name, variable). Non-trainable entries (BatchNorm running statistics)
    /// must be left out by the caller. `max_iter` is the run's length (the cosine schedule's end).
    pub fn new(mut params: Vec<(String, Var)>, cfg: SolverConfig, max_iter: usize) -> Self {
        params.sort_by(|a, b| a.0.cmp(&b.0));
        Self {
            params,
            state: HashMap::new(),
            cfg,
            max_iter,
            adam_steps: 0,
            trait_steps: 0,
            fixed_lr: None,
            cpu_fast_path: true,
        }
    }

    /// Turns the in-place CPU update off (`false`: f32 CPU parameters take the tensor-op chain
    /// that other devices run) or back on (the default). The weights are bit-identical either
    /// way; the switch exists for side-by-side timing (the `optim_step` example).
    pub fn use_cpu_fast_path(&mut self, on: bool) {
        self.cpu_fast_path = on;
    }

    /// The optimised variables, by name in name order (the order of [`Gradients`]).
    pub fn params(&self) -> &[(String, Var)] {
        &self.params
    }

    /// The gradient of every parameter in `grads` (still on its device), in parameter order.
    pub fn collect(&self, grads: &GradStore) -> Vec<Option<Tensor>> {
        self.params.iter().map(|(_, var)| grads.get(var.as_tensor()).cloned()).collect()
    }

    /// The gradients of all parameters that have one, with their global L2 norm (for clipping,
    /// and for the caller's non-finite check): [`Optimizer::collect`] then [`Gradients::new`].
    pub fn gradients(&self, grads: &GradStore) -> candle_core::Result<Gradients> {
        Gradients::new(self.collect(grads))
    }

    /// One step at `iteration` (which sets the LR through the schedule, unless
    /// `set_learning_rate` fixed it) with gradients from [`Optimizer::gradients`]. A non-finite
    /// norm must be handled by the caller (the trainer skips such steps).
    pub fn apply(&mut self, grads: Gradients, iteration: usize) -> candle_core::Result<StepStats> {
        let grad_norm = grads.norm;
        let lr = self.fixed_lr.unwrap_or_else(|| self.cfg.lr_at(iteration, self.max_iter));
        let clip = match self.cfg.clip_grad_norm {
            Some(max) if grad_norm > max => (max / (grad_norm + 1e-6)) as f32,
            _ => 1.0,
        };
        if self.cfg.optimizer == OptimizerKind::AdamW {
            self.adam_steps += 1;
        }
        for ((name, var), g) in self.params.iter().zip(grads.values) {
            let Some(g) = g else { continue };
            if g.dims() != var.dims() {
                candle_core::bail!("gradient of {name} has shape {:?}, the parameter {:?}", g.dims(), var.dims());
            }
            let g = g.to_dtype(var.dtype())?;
            let w = var.as_tensor();
            if self.cpu_fast_path && cpu_step::applies(w) {
                cpu_update(&self.cfg, self.adam_steps, &mut self.state, name, w, &g.contiguous()?, (clip, lr))?;
                continue;
            }
            let g = if clip != 1.0 { scale(&g, clip)? } else { g };
            let wd = if var.rank() >= 2 { self.cfg.weight_decay as f32 } else { 0.0 };
            let lr32 = lr as f32;
            let updated = match self.cfg.optimizer {
                OptimizerKind::Sgd => {
                    let mu = self.cfg.momentum as f32;
                    // PyTorch: d_p = g + wd w; v = mu v + d_p (v = d_p at the first step).
                    let g = if wd != 0.0 { (g + scale(w, wd)?)? } else { g };
                    let v = match self.state.get(name) {
                        Some(v) if mu != 0.0 => (scale(v, mu)? + g)?,
                        _ => g,
                    };
                    let w = (w - scale(&v, lr32)?)?;
                    self.state.insert(name.clone(), v);
                    w
                }
                OptimizerKind::AdamW => {
                    let (b1, b2) = (self.cfg.betas.0 as f32, self.cfg.betas.1 as f32);
                    let t = self.adam_steps as i32;
                    let c1 = 1.0 - self.cfg.betas.0.powi(t);
                    let sqrt_c2 = (1.0 - self.cfg.betas.1.powi(t)).sqrt() as f32;
                    let step_size = (lr / c1) as f32;
                    let eps = self.cfg.eps as f32;
                    let decay = 1.0 - lr32 * wd;
                    let (m_key, v_key) = (format!("m.{name}"), format!("v.{name}"));
                    // m = b1 m + (1 - b1) g; v = b2 v + ((1 - b2) g) g (zero state at the start).
                    let m_new = scale(&g, 1.0 - b1)?;
                    let m = match self.state.get(&m_key) {
                        Some(m) => (scale(m, b1)? + m_new)?,
                        None => m_new,
                    };
                    let v_new = (scale(&g, 1.0 - b2)? * &g)?;
                    let v = match self.state.get(&v_key) {
                        Some(v) => (scale(v, b2)? + v_new)?,
                        None => v_new,
                    };
                    // PyTorch: denom = sqrt(v) / sqrt(c2) + eps; w = w (1 - lr wd) - (lr / c1) m / denom.
                    let sqrt_c2 = Tensor::new(sqrt_c2, w.device())?.to_dtype(w.dtype())?;
                    let denom = v.sqrt()?.broadcast_div(&sqrt_c2)?.affine(1.0, f64::from(eps))?;
                    let w = (scale(w, decay)? - (scale(&m, step_size)? / denom)?)?;
                    self.state.insert(m_key, m);
                    self.state.insert(v_key, v);
                    w
                }
            };
            var.set(&updated)?;
        }
        Ok(StepStats { grad_norm, lr })
    }

    /// The parameter a state key belongs to.
    fn param_of(&self, key: &str) -> Option<&Var> {
        let name = match self.cfg.optimizer {
            OptimizerKind::Sgd => Some(key),
            OptimizerKind::AdamW => key.strip_prefix("m.").or_else(|| key.strip_prefix("v.")),
        }?;
        self.params.iter().find(|(p, _)| p == name).map(|(_, v)| v)
    }

    /// Saves the state buffers (each in its parameter's shape, copied to the host) and AdamW's
    /// update count to a safetensors file.
    pub fn save(&self, path: &Path) -> candle_core::Result<()> {
        let mut out = HashMap::new();
        for (key, values) in &self.state {
            out.insert(key.clone(), values.to_device(&Device::Cpu)?);
        }
        if self.cfg.optimizer == OptimizerKind::AdamW {
            out.insert(ADAM_STEPS.into(), Tensor::new(&[self.adam_steps as f64], &Device::Cpu)?);
        }
        candle_core::safetensors::save(&out, path)
    }

    /// Restores state saved by [`Optimizer::save`] with the same optimiser kind; keys that do
    /// not belong to this optimiser's parameters, or buffers of the wrong size, are an error.
    pub fn load(&mut self, path: &Path) -> candle_core::Result<()> {
        let mut loaded = candle_core::safetensors::load(path, &Device::Cpu)?;
        let adam_steps = match loaded.remove(ADAM_STEPS) {
            Some(t) if self.cfg.optimizer == OptimizerKind::AdamW => {
                let values = t.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?;
                match values[..] {
                    [n] if n.is_finite() && n >= 0.0 && n.fract() == 0.0 => n as u64,
                    _ => candle_core::bail!(
                        "{}: {ADAM_STEPS} holds {values:?}, expected one whole number of AdamW updates",
                        path.display()
                    ),
                }
            }
            Some(_) => candle_core::bail!("{}: AdamW state, but the config's optimizer is sgd", path.display()),
            None if self.cfg.optimizer == OptimizerKind::AdamW && !loaded.is_empty() => {
                candle_core::bail!("{}: SGD state, but the config's optimizer is adamw", path.display())
            }
            None => 0,
        };
        let mut state = HashMap::new();
        for (key, t) in loaded {
            let Some(var) = self.param_of(&key) else {
                candle_core::bail!("{}: optimiser state {key:?} for an unknown parameter", path.display());
            };
            if t.dims() != var.dims() {
                candle_core::bail!(
                    "{}: optimiser state {key:?} has shape {:?}, its parameter {:?}",
                    path.display(),
                    t.dims(),
                    var.dims()
                );
            }
            state.insert(key, t.to_dtype(var.dtype())?.to_device(var.device())?);
        }
        self.state = state;
        self.adam_steps = adam_steps;
        Ok(())
    }
}

impl candle_nn::Optimizer for Optimizer {
    type Config = OptimizerConfig;

    /// Unnamed variables get the names `param.00000`, `param.00001`, ... in the order given
    /// (they key the saved state).
    fn new(vars: Vec<Var>, config: OptimizerConfig) -> candle_core::Result<Self> {
        let named = vars.into_iter().enumerate().map(|(i, v)| (format!("param.{i:05}"), v)).collect();
        Ok(Optimizer::new(named, config.solver, config.max_iter))
    }

    /// One step at the optimiser's own schedule position (one per call): the gradients clipped
    /// and applied; a step whose gradient norm is not finite is skipped.
    fn step(&mut self, grads: &GradStore) -> candle_core::Result<()> {
        let grads = self.gradients(grads)?;
        if grads.norm.is_finite() {
            self.apply(grads, self.trait_steps)?;
        }
        self.trait_steps += 1;
        Ok(())
    }

    fn learning_rate(&self) -> f64 {
        self.fixed_lr.unwrap_or_else(|| self.cfg.lr_at(self.trait_steps, self.max_iter))
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.fixed_lr = Some(lr);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_matches_detectron2_warmup_multistep() {
        let cfg = SolverConfig { warmup_iters: 100, steps: vec![200, 300], ..Default::default() };
        // iteration 0: base * warmup_factor.
        assert!((cfg.lr_at(0, 1000) - 0.02 * 0.001).abs() < 1e-15);
        // iteration 50: alpha 0.5 -> factor 0.001 * 0.5 + 0.5 = 0.5005.
        assert!((cfg.lr_at(50, 1000) - 0.02 * 0.5005).abs() < 1e-15);
        assert_eq!(cfg.lr_at(100, 1000), 0.02);
        assert!((cfg.lr_at(200, 1000) - 0.002).abs() < 1e-15);
        assert!((cfg.lr_at(300, 1000) - 0.0002).abs() < 1e-15);
    }

    #[test]
    fn cosine_schedule_matches_detectron2_warmup_cosine() {
        let cfg = SolverConfig { warmup_iters: 100, schedule: LrSchedule::Cosine, ..Default::default() };
        // Warm-up factor times the cosine: at 50 of 400, 0.5005 * 0.5 (1 + cos(pi / 8)).
        let want = 0.02 * 0.5005 * 0.5 * (1.0 + (std::f64::consts::PI / 8.0).cos());
        assert!((cfg.lr_at(50, 400) - want).abs() < 1e-15);
        assert!((cfg.lr_at(200, 400) - 0.01).abs() < 1e-15);
        assert!(cfg.lr_at(399, 400) < 0.02 * 1e-4);
        assert_eq!(cfg.lr_at(400, 400), 0.0);
    }

    #[test]
    fn sgd_matches_hand_computed_momentum_and_decay() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let w = Var::from_slice(&[1.0f32, 2.0, 3.0, 4.0], (2, 2), &dev)?;
        let b = Var::from_slice(&[1.0f32, -1.0], 2, &dev)?;
        let cfg = SolverConfig {
            base_lr: 0.1,
            momentum: 0.5,
            weight_decay: 0.01,
            warmup_iters: 0,
            clip_grad_norm: None,
            ..Default::default()
        };
        let mut opt = Optimizer::new(vec![("w".into(), w.clone()), ("b".into(), b.clone())], cfg, 100);
        for it in 0..2 {
            // loss = sum(w) + sum(b): gradient 1 everywhere.
            let loss = (w.as_tensor().sum_all()? + b.as_tensor().sum_all()?)?;
            let grads = loss.backward()?;
            opt.apply(opt.gradients(&grads)?, it)?;
        }
        // w (decayed): g1 = 1 + 0.01 w0; v1 = g1; w1 = w0 - 0.1 v1.
        //             g2 = 1 + 0.01 w1; v2 = 0.5 v1 + g2; w2 = w1 - 0.1 v2.
        let expect_w: Vec<f32> = [1.0f32, 2.0, 3.0, 4.0]
            .iter()
            .map(|&w0| {
                let g1 = 1.0 + 0.01 * w0;
                let w1 = w0 - 0.1 * g1;
                let g2 = 1.0 + 0.01 * w1;
                let v2 = 0.5 * g1 + g2;
                w1 - 0.1 * v2
            })
            .collect();
        let got_w: Vec<f32> = w.as_tensor().flatten_all()?.to_vec1()?;
        for (g, e) in got_w.iter().zip(&expect_w) {
            assert!((g - e).abs() < 1e-6, "{got_w:?} vs {expect_w:?}");
        }
        // b (no decay): v1 = 1, v2 = 1.5; b2 = b0 - 0.1 - 0.15.
        let got_b: Vec<f32> = b.as_tensor().to_vec1()?;
        assert!((got_b[0] - 0.75).abs() < 1e-6 && (got_b[1] + 1.25).abs() < 1e-6, "{got_b:?}");
        Ok(())
    }

    #[test]
    fn adamw_matches_hand_computed_pytorch_update() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let w = Var::from_slice(&[1.0f32, 2.0, 3.0, 4.0], (2, 2), &dev)?;
        let b = Var::from_slice(&[1.0f32, -1.0], 2, &dev)?;
        let cfg = SolverConfig {
            optimizer: OptimizerKind::AdamW,
            base_lr: 0.1,
            weight_decay: 0.01,
            warmup_iters: 0,
            clip_grad_norm: None,
            ..Default::default()
        };
        let mut opt = Optimizer::new(vec![("w".into(), w.clone()), ("b".into(), b.clone())], cfg, 100);
        // loss = sum(w^2) + sum(b): gradients 2w and 1.
        let mut expect_w = [1.0f64, 2.0, 3.0, 4.0];
        let mut expect_b = [1.0f64, -1.0];
        let (mut mw, mut vw, mut mb, mut vb) = ([0.0f64; 4], [0.0f64; 4], [0.0f64; 2], [0.0f64; 2]);
        for it in 0..3 {
            let loss = (w.as_tensor().sqr()?.sum_all()? + b.as_tensor().sum_all()?)?;
            let grads = loss.backward()?;
            opt.apply(opt.gradients(&grads)?, it)?;
            let t = it as i32 + 1;
            let (c1, c2) = (1.0 - 0.9f64.powi(t), 1.0 - 0.999f64.powi(t));
            for k in 0..4 {
                let g = 2.0 * expect_w[k];
                mw[k] = 0.9 * mw[k] + 0.1 * g;
                vw[k] = 0.999 * vw[k] + 0.001 * g * g;
                expect_w[k] = expect_w[k] * (1.0 - 0.1 * 0.01) - 0.1 / c1 * mw[k] / (vw[k].sqrt() / c2.sqrt() + 1e-8);
            }
            for k in 0..2 {
                mb[k] = 0.9 * mb[k] + 0.1;
                vb[k] = 0.999 * vb[k] + 0.001;
                expect_b[k] -= 0.1 / c1 * mb[k] / (vb[k].sqrt() / c2.sqrt() + 1e-8);
            }
        }
        let got_w: Vec<f32> = w.as_tensor().flatten_all()?.to_vec1()?;
        let got_b: Vec<f32> = b.as_tensor().to_vec1()?;
        for (g, e) in got_w.iter().zip(&expect_w).chain(got_b.iter().zip(&expect_b)) {
            assert!((*g as f64 - e).abs() < 1e-5, "{got_w:?} {got_b:?} vs {expect_w:?} {expect_b:?}");
        }
        Ok(())
    }

    #[test]
    fn adamw_state_round_trips_and_kinds_do_not_mix() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let dir = std::env::temp_dir().join(format!("radfuse-adamw-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let path = dir.join("opt.safetensors");
        let adam = SolverConfig { optimizer: OptimizerKind::AdamW, warmup_iters: 0, ..Default::default() };
        let run = |opt: &mut Optimizer, w: &Var, from: usize, to: usize| -> candle_core::Result<()> {
            for it in from..to {
                let grads = w.as_tensor().sqr()?.sum_all()?.backward()?;
                opt.apply(opt.gradients(&grads)?, it)?;
            }
            Ok(())
        };
        // Four steps in one go equal two, save, load into a fresh optimiser, two more.
        let w1 = Var::from_slice(&[1.0f32, -2.0], 2, &dev)?;
        let mut o1 = Optimizer::new(vec![("w".into(), w1.clone())], adam.clone(), 10);
        run(&mut o1, &w1, 0, 4)?;
        let w2 = Var::from_slice(&[1.0f32, -2.0], 2, &dev)?;
        let mut o2 = Optimizer::new(vec![("w".into(), w2.clone())], adam.clone(), 10);
        run(&mut o2, &w2, 0, 2)?;
        o2.save(&path)?;
        let mut o3 = Optimizer::new(vec![("w".into(), w2.clone())], adam, 10);
        o3.load(&path)?;
        run(&mut o3, &w2, 2, 4)?;
        assert_eq!(w1.as_tensor().to_vec1::<f32>()?, w2.as_tensor().to_vec1::<f32>()?);
        // AdamW state into an SGD optimiser is refused, with the file named.
        let mut sgd = Optimizer::new(vec![("w".into(), w2.clone())], SolverConfig::default(), 10);
        let err = sgd.load(&path).unwrap_err().to_string();
        assert!(err.contains("opt.safetensors") && err.contains("sgd"), "{err}");
        std::fs::remove_dir_all(&dir)?;
        Ok(())
    }

    /// The former host implementation of one step (gradients pulled to the host, one fused f32
    /// loop per parameter, weights uploaded), kept as the reference the device update must
    /// reproduce. `state`: SGD momentum or AdamW (m, v) per parameter; `t`: AdamW's step count.
    fn host_reference_step(
        cfg: &SolverConfig,
        params: &[(String, Var)],
        state: &mut HashMap<String, Vec<f32>>,
        t: i32,
        grads: &GradStore,
        lr: f64,
    ) -> candle_core::Result<()> {
        let host = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
        let mut values = Vec::new();
        let mut sum = 0f64;
        for (_, var) in params {
            let g = grads.get(var.as_tensor()).map(host).transpose()?;
            if let Some(g) = &g {
                sum += g.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>();
            }
            values.push(g);
        }
        let norm = sum.sqrt();
        let clip = match cfg.clip_grad_norm {
            Some(max) if norm > max => (max / (norm + 1e-6)) as f32,
            _ => 1.0,
        };
        for ((name, var), g) in params.iter().zip(values) {
            let Some(g) = g else { continue };
            let mut w = host(var.as_tensor())?;
            let n = w.len();
            let wd = if var.rank() >= 2 { cfg.weight_decay as f32 } else { 0.0 };
            let lr32 = lr as f32;
            match cfg.optimizer {
                OptimizerKind::Sgd => {
                    let mu = cfg.momentum as f32;
                    let fresh = mu == 0.0 || !state.contains_key(name);
                    let v = state.entry(name.clone()).or_insert_with(|| vec![0.0; n]);
                    for i in 0..n {
                        let gi = g[i] * clip + wd * w[i];
                        v[i] = if fresh { gi } else { mu * v[i] + gi };
                        w[i] -= lr32 * v[i];
                    }
                }
                OptimizerKind::AdamW => {
                    let (b1, b2) = (cfg.betas.0 as f32, cfg.betas.1 as f32);
                    let c1 = 1.0 - cfg.betas.0.powi(t);
                    let sqrt_c2 = (1.0 - cfg.betas.1.powi(t)).sqrt() as f32;
                    let step_size = (lr / c1) as f32;
                    let eps = cfg.eps as f32;
                    let decay = 1.0 - lr32 * wd;
                    let mut m = state.remove(&format!("m.{name}")).unwrap_or_else(|| vec![0.0; n]);
                    let mut v = state.remove(&format!("v.{name}")).unwrap_or_else(|| vec![0.0; n]);
                    for i in 0..n {
                        let gi = g[i] * clip;
                        m[i] = b1 * m[i] + (1.0 - b1) * gi;
                        v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
                        w[i] = w[i] * decay - step_size * m[i] / (v[i].sqrt() / sqrt_c2 + eps);
                    }
                    state.insert(format!("m.{name}"), m);
                    state.insert(format!("v.{name}"), v);
                }
            }
            var.set(&Tensor::from_vec(w, var.shape(), var.device())?)?;
        }
        Ok(())
    }

    #[test]
    fn both_update_paths_are_bit_identical_to_the_host_loop_they_replaced() -> candle_core::Result<()> {
        use rand::{Rng, SeedableRng};
        let dev = Device::Cpu;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut random = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-2.0f32..2.0)).collect() };
        let base = SolverConfig { base_lr: 0.05, warmup_iters: 3, ..Default::default() };
        let cases = [
            ("sgd, clipping on", SolverConfig { clip_grad_norm: Some(0.5), ..base.clone() }),
            ("sgd, no clipping", SolverConfig { clip_grad_norm: None, ..base.clone() }),
            ("sgd, no momentum", SolverConfig { momentum: 0.0, weight_decay: 0.0, ..base.clone() }),
            (
                "adamw, clipping on",
                SolverConfig { optimizer: OptimizerKind::AdamW, clip_grad_norm: Some(0.5), ..base.clone() },
            ),
            ("adamw, no clipping", SolverConfig { optimizer: OptimizerKind::AdamW, clip_grad_norm: None, ..base }),
        ];
        for (what, cfg) in cases {
            // Two parameters of rank 2 (decayed) and one of rank 1 (not); a loss whose gradient
            // depends on the weights, so the steps differ.
            let init = [(vec![3, 5], random(15)), (vec![4, 2], random(8)), (vec![6], random(6))];
            let coeffs = Tensor::from_vec(random(15), (3, 5), &dev)?;
            let make = || -> candle_core::Result<Vec<(String, Var)>> {
                init.iter()
                    .enumerate()
                    .map(|(k, (shape, v))| Ok((format!("p{k}"), Var::from_slice(v, shape.as_slice(), &dev)?)))
                    .collect()
            };
            let loss = |p: &[(String, Var)]| -> candle_core::Result<Tensor> {
                let a = (p[0].1.as_tensor() * &coeffs)?.sqr()?.sum_all()?;
                let b = p[1].1.as_tensor().powf(3.0)?.sum_all()?;
                let c = p[2].1.as_tensor().sin()?.sum_all()?;
                (a + b)? + c
            };
            // The in-place CPU path (the default), the tensor-op chain (what CUDA runs) and the
            // host reference, side by side.
            let fast_params = make()?;
            let chain_params = make()?;
            let host_params = make()?;
            let mut fast = Optimizer::new(fast_params.clone(), cfg.clone(), 20);
            let mut chain = Optimizer::new(chain_params.clone(), cfg.clone(), 20);
            chain.use_cpu_fast_path(false);
            let mut state = HashMap::new();
            for it in 0..6 {
                let grads = loss(&fast_params)?.backward()?;
                fast.apply(fast.gradients(&grads)?, it)?;
                let grads = loss(&chain_params)?.backward()?;
                chain.apply(chain.gradients(&grads)?, it)?;
                let grads = loss(&host_params)?.backward()?;
                host_reference_step(&cfg, &host_params, &mut state, it as i32 + 1, &grads, cfg.lr_at(it, 20))?;
                for (path, params) in [("in-place", &fast_params), ("tensor-op", &chain_params)] {
                    for ((name, d), (_, h)) in params.iter().zip(&host_params) {
                        let (d, h) = (
                            d.as_tensor().flatten_all()?.to_vec1::<f32>()?,
                            h.as_tensor().flatten_all()?.to_vec1::<f32>()?,
                        );
                        let same = d.iter().zip(&h).all(|(a, b)| a.to_bits() == b.to_bits());
                        assert!(same, "{what}, {path} path, step {it}, {name}: {d:?} vs {h:?}");
                    }
                }
            }
        }
        Ok(())
    }

    #[test]
    fn clipping_scales_the_global_norm() -> candle_core::Result<()> {
        let dev = Device::Cpu;
        let w = Var::from_slice(&[0.0f32, 0.0], 2, &dev)?;
        let cfg = SolverConfig {
            base_lr: 1.0,
            momentum: 0.0,
            weight_decay: 0.0,
            warmup_iters: 0,
            clip_grad_norm: Some(1.0),
            ..Default::default()
        };
        let mut opt = Optimizer::new(vec![("w".into(), w.clone())], cfg, 100);
        // gradient (3, 4): norm 5, clipped to norm 1 -> step (-0.6, -0.8).
        let coeffs = Tensor::from_slice(&[3.0f32, 4.0], 2, &dev)?;
        let grads = (w.as_tensor() * &coeffs)?.sum_all()?.backward()?;
        let stats = opt.apply(opt.gradients(&grads)?, 0)?;
        assert!((stats.grad_norm - 5.0).abs() < 1e-9);
        let got: Vec<f32> = w.as_tensor().to_vec1()?;
        assert!((got[0] + 0.6).abs() < 1e-5 && (got[1] + 0.8).abs() < 1e-5, "{got:?}");
        Ok(())
    }

    #[test]
    fn the_candle_optimizer_trait_steps_like_apply_and_fits_a_line() -> candle_core::Result<()> {
        use candle_nn::Optimizer as _;
        let dev = Device::Cpu;
        let solver = SolverConfig {
            optimizer: OptimizerKind::AdamW,
            base_lr: 0.1,
            warmup_iters: 0,
            clip_grad_norm: None,
            ..Default::default()
        };
        // Fit y = 3 x - 1 through `backward_step`, the trait's default loop.
        let xs = Tensor::new(&[[0f32], [1.0], [2.0], [3.0]], &dev)?;
        let ys = Tensor::new(&[[-1f32], [2.0], [5.0], [8.0]], &dev)?;
        let w = Var::zeros((1, 1), DType::F32, &dev)?;
        let b = Var::zeros(1, DType::F32, &dev)?;
        let cfg = OptimizerConfig { solver: solver.clone(), max_iter: 400 };
        let mut opt = <Optimizer as candle_nn::Optimizer>::new(vec![w.clone(), b.clone()], cfg)?;
        for _ in 0..400 {
            let pred = xs.matmul(w.as_tensor())?.broadcast_add(b.as_tensor())?;
            let loss = (pred - &ys)?.sqr()?.mean_all()?;
            opt.backward_step(&loss)?;
        }
        let (w_fit, b_fit) = (w.as_tensor().to_vec2::<f32>()?[0][0], b.as_tensor().to_vec1::<f32>()?[0]);
        assert!((w_fit - 3.0).abs() < 0.05 && (b_fit + 1.0).abs() < 0.1, "w {w_fit} b {b_fit}");
        assert_eq!(opt.learning_rate(), solver.lr_at(400, 400));
        opt.set_learning_rate(0.5);
        assert_eq!(opt.learning_rate(), 0.5);

        // One trait step equals one `apply` at the same schedule position.
        let p = Var::from_slice(&[1f32, -2.0], 2, &dev)?;
        let q = Var::from_slice(&[1f32, -2.0], 2, &dev)?;
        let mut by_trait = <Optimizer as candle_nn::Optimizer>::new(
            vec![p.clone()],
            OptimizerConfig { solver: solver.clone(), max_iter: 10 },
        )?;
        let mut by_apply = Optimizer::new(vec![("param.00000".into(), q.clone())], solver, 10);
        for it in 0..3 {
            by_trait.step(&p.as_tensor().sqr()?.sum_all()?.backward()?)?;
            let grads = by_apply.gradients(&q.as_tensor().sqr()?.sum_all()?.backward()?)?;
            by_apply.apply(grads, it)?;
        }
        assert_eq!(p.as_tensor().to_vec1::<f32>()?, q.as_tensor().to_vec1::<f32>()?);
        Ok(())
    }
}
