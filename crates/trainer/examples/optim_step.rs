//! Times one optimiser step on a preset's parameters (default `tiny`) on the CPU, three ways
//! interleaved in one process so all see the same machine load: `trainer::Optimizer`'s in-place
//! CPU update (the default), its tensor-op chain (what CUDA runs), and the single-threaded host
//! loop the optimiser once had (gradients and weights copied to the host, one fused f32 loop per
//! parameter, weights uploaded). The optimiser's two timings include the gradient norm; the host
//! loop, with clipping off, needs none. Gradients are fixed
//! pseudo-random tensors.
//! `cargo run --release -p trainer --example optim_step -- [tiny|paper] [REPS]`

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use trainer::{Gradients, Optimizer, OptimizerKind, SolverConfig, TrainConfig};

/// The former host update (AdamW or SGD, no clipping), kept here only for this comparison.
fn host_step(
    cfg: &SolverConfig,
    params: &[(String, Var)],
    grads: &[Tensor],
    state: &mut HashMap<String, Vec<f32>>,
    t: i32,
) {
    let host = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let lr = cfg.base_lr;
    for ((name, var), g) in params.iter().zip(grads) {
        let g = host(g);
        let mut w = host(var.as_tensor());
        let n = w.len();
        let wd = if var.rank() >= 2 { cfg.weight_decay as f32 } else { 0.0 };
        let lr32 = lr as f32;
        match cfg.optimizer {
            OptimizerKind::Sgd => {
                let mu = cfg.momentum as f32;
                let fresh = !state.contains_key(name);
                let v = state.entry(name.clone()).or_insert_with(|| vec![0.0; n]);
                for i in 0..n {
                    let gi = g[i] + wd * w[i];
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
                    m[i] = b1 * m[i] + (1.0 - b1) * g[i];
                    v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
                    w[i] = w[i] * decay - step_size * m[i] / (v[i].sqrt() / sqrt_c2 + eps);
                }
                state.insert(format!("m.{name}"), m);
                state.insert(format!("v.{name}"), v);
            }
        }
        var.set(&Tensor::from_vec(w, var.shape(), var.device()).unwrap()).unwrap();
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Median and minimum of a list of milliseconds.
fn stats(v: &[f64]) -> (f64, f64) {
    (median(v.to_vec()), v.iter().cloned().fold(f64::INFINITY, f64::min))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let preset = args.next().unwrap_or_else(|| "tiny".into());
    let reps: usize = args.next().map(|n| n.parse()).transpose()?.unwrap_or(15);
    let mut cfg = TrainConfig::from_name_or_path(&preset)?;
    cfg.solver.clip_grad_norm = None;
    let dev = Device::Cpu;
    let models = [0, 1, 2].map(|_| detector::Detector::new(&cfg.model(), 0, &dev));
    let [fast_model, chain_model, host_model] = models;
    let (fast_params, chain_params, host_params) =
        (fast_model?.trainable(), chain_model?.trainable(), host_model?.trainable());
    let count: usize = fast_params.iter().map(|(_, v)| v.elem_count()).sum();
    let grads: Vec<Tensor> =
        fast_params.iter().map(|(_, v)| Tensor::randn(0f32, 1e-3f32, v.shape(), &dev)).collect::<Result<_, _>>()?;
    let mut fast = Optimizer::new(fast_params, cfg.solver.clone(), reps + 1);
    let mut chain = Optimizer::new(chain_params, cfg.solver.clone(), reps + 1);
    chain.use_cpu_fast_path(false);
    let mut state = HashMap::new();
    let (mut fast_ms, mut chain_ms, mut host_ms) = (Vec::new(), Vec::new(), Vec::new());
    for it in 0..reps {
        for (opt, times) in [(&mut fast, &mut fast_ms), (&mut chain, &mut chain_ms)] {
            let t0 = Instant::now();
            opt.apply(Gradients::new(grads.iter().cloned().map(Some).collect())?, it)?;
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        let t0 = Instant::now();
        host_step(&cfg.solver, &host_params, &grads, &mut state, it as i32 + 1);
        host_ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let ((f, fmin), (c, cmin), (h, hmin)) = (stats(&fast_ms), stats(&chain_ms), stats(&host_ms));
    println!(
        "{preset} ({:?}, {count} parameters in {} tensors), {reps} steps each, interleaved, median (min) ms: \
         in-place {f:.1} ({fmin:.1}), tensor-op chain {c:.1} ({cmin:.1}), host loop {h:.1} ({hmin:.1})",
        cfg.solver.optimizer,
        grads.len(),
    );
    Ok(())
}
