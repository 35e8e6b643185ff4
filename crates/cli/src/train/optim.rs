//! SGD with momentum and decoupled-from-norm weight decay, the warm-up + step LR schedule, and
//! gradient clipping: what candle-nn's `SGD` lacks (REFERENCE.md §3).

use std::collections::HashMap;
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use serde::{Deserialize, Serialize};

/// Optimiser and schedule settings. Defaults: the paper (SGD, LR 0.02, batch 4) and detectron2's
/// solver defaults where the paper is silent (momentum 0.9, weight decay 1e-4, linear warm-up
/// from 0.001 over 1000 iterations, step decay by 0.1).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SolverConfig {
    /// Base learning rate (the paper: 0.02).
    #[serde(default = "default_lr")]
    pub base_lr: f64,
    /// Momentum (detectron2 SOLVER.MOMENTUM 0.9).
    #[serde(default = "default_momentum")]
    pub momentum: f64,
    /// Weight decay on weights of rank >= 2 (detectron2 SOLVER.WEIGHT_DECAY 1e-4). BatchNorm
    /// parameters and biases (rank 1) get none.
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
            base_lr: default_lr(),
            momentum: default_momentum(),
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

/// SGD with momentum, PyTorch semantics (`v = mu v + g`, `w -= lr v`, no dampening), weight
/// decay added to the gradient of rank >= 2 parameters only.
pub struct Sgd {
    /// Trainable variables by name, in name order (deterministic iteration).
    params: Vec<(String, Var)>,
    /// Momentum buffers, by parameter name, created on first use.
    velocity: HashMap<String, Tensor>,
    cfg: SolverConfig,
    /// The run's length (the cosine schedule's end).
    max_iter: usize,
}

impl Sgd {
    /// Optimises `params` (name, variable). Non-trainable entries (BatchNorm running statistics)
    /// must be left out by the caller. `max_iter` is the run's length (the cosine schedule's end).
    pub fn new(mut params: Vec<(String, Var)>, cfg: SolverConfig, max_iter: usize) -> Self {
        params.sort_by(|a, b| a.0.cmp(&b.0));
        Self { params, velocity: HashMap::new(), cfg, max_iter }
    }

    /// Global L2 norm of the gradients of all parameters that have one.
    pub fn grad_norm(&self, grads: &GradStore) -> candle_core::Result<f64> {
        let mut sum = 0f64;
        for (_, var) in &self.params {
            if let Some(g) = grads.get(var.as_tensor()) {
                sum += g.sqr()?.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
            }
        }
        Ok(sum.sqrt())
    }

    /// One step at `iteration` (which sets the LR through the schedule), given the gradients'
    /// global norm from [`Sgd::grad_norm`] (for clipping). A non-finite norm must be handled by
    /// the caller (the trainer skips such steps).
    pub fn step(&mut self, grads: &GradStore, iteration: usize, grad_norm: f64) -> candle_core::Result<StepStats> {
        let lr = self.cfg.lr_at(iteration, self.max_iter);
        let clip_scale = match self.cfg.clip_grad_norm {
            Some(max) if grad_norm > max => max / (grad_norm + 1e-6),
            _ => 1.0,
        };
        for (name, var) in &self.params {
            let Some(grad) = grads.get(var.as_tensor()) else { continue };
            // Detached: a gradient can carry its graph (and with it the step's activations),
            // which the momentum buffer would otherwise keep alive from step to step.
            let grad = grad.detach();
            let w = var.as_tensor().detach();
            let mut g = if clip_scale != 1.0 { (grad * clip_scale)? } else { grad };
            if self.cfg.weight_decay != 0.0 && var.rank() >= 2 {
                g = (g + (&w * self.cfg.weight_decay)?)?;
            }
            let v = match self.velocity.get(name) {
                Some(prev) if self.cfg.momentum != 0.0 => ((prev * self.cfg.momentum)? + g)?,
                _ => g,
            };
            var.set(&(w - (&v * lr)?)?)?;
            self.velocity.insert(name.clone(), v);
        }
        Ok(StepStats { grad_norm, lr })
    }

    /// Saves the momentum buffers to a safetensors file.
    pub fn save(&self, path: &Path) -> candle_core::Result<()> {
        candle_core::safetensors::save(&self.velocity, path)
    }

    /// Restores momentum buffers saved by [`Sgd::save`]; names not in this optimiser are an error.
    pub fn load(&mut self, path: &Path, device: &Device) -> candle_core::Result<()> {
        let loaded = candle_core::safetensors::load(path, device)?;
        for name in loaded.keys() {
            if !self.params.iter().any(|(n, _)| n == name) {
                candle_core::bail!("{}: momentum for unknown parameter {name:?}", path.display());
            }
        }
        self.velocity = loaded;
        Ok(())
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
        let mut opt = Sgd::new(vec![("w".into(), w.clone()), ("b".into(), b.clone())], cfg, 100);
        for it in 0..2 {
            // loss = sum(w) + sum(b): gradient 1 everywhere.
            let loss = (w.as_tensor().sum_all()? + b.as_tensor().sum_all()?)?;
            let grads = loss.backward()?;
            let norm = opt.grad_norm(&grads)?;
            opt.step(&grads, it, norm)?;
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
        let mut opt = Sgd::new(vec![("w".into(), w.clone())], cfg, 100);
        // gradient (3, 4): norm 5, clipped to norm 1 -> step (-0.6, -0.8).
        let coeffs = Tensor::from_slice(&[3.0f32, 4.0], 2, &dev)?;
        let grads = (w.as_tensor() * &coeffs)?.sum_all()?.backward()?;
        let norm = opt.grad_norm(&grads)?;
        let stats = opt.step(&grads, 0, norm)?;
        assert!((stats.grad_norm - 5.0).abs() < 1e-9);
        let got: Vec<f32> = w.as_tensor().to_vec1()?;
        assert!((got[0] + 0.6).abs() < 1e-5 && (got[1] + 0.8).abs() < 1e-5, "{got:?}");
        Ok(())
    }
}
