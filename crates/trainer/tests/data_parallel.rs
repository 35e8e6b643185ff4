//! Data-parallel training on the CPU, ranks as threads ([`trainer::parallel::LocalGroup`]):
//! N ranks with batch b take the step one process takes with batch N b, and the trainer's ranks
//! stay identical, write only through rank 0 and resume exactly.

use std::path::Path;

use candle_core::{DType, Device, Module, ModuleT, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use trainer::parallel::{GradSync, LocalGroup, all_reduce_gradients};
use trainer::{Gradients, Optimizer, SolverConfig, Start, TrainConfig, TrainJob, Trainer};

/// A small network (linear, BatchNorm, ReLU, linear) and its mean squared error over a batch.
struct Net {
    fc1: candle_nn::Linear,
    bn: candle_nn::BatchNorm,
    fc2: candle_nn::Linear,
}

impl Net {
    fn new(varmap: &VarMap) -> Net {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        Net {
            fc1: candle_nn::linear(6, 8, vb.pp("fc1")).unwrap(),
            bn: candle_nn::batch_norm(8, candle_nn::BatchNormConfig::default(), vb.pp("bn")).unwrap(),
            fc2: candle_nn::linear(8, 3, vb.pp("fc2")).unwrap(),
        }
    }

    /// x: (B, 6), y: (B, 3); the mean over the batch of the squared error. `batch_stats`: the
    /// BatchNorm normalises with this batch's statistics (training mode) instead of its running
    /// statistics.
    fn loss(&self, x: &Tensor, y: &Tensor, batch_stats: bool) -> Tensor {
        let h = self.bn.forward_t(&self.fc1.forward(x).unwrap(), batch_stats).unwrap().relu().unwrap();
        (self.fc2.forward(&h).unwrap() - y).unwrap().sqr().unwrap().sum(1).unwrap().mean_all().unwrap()
    }
}

/// The same initial weights for every copy of the network (the varmap's random init replaced
/// by fixed values).
fn net_copy(init: &[(String, Tensor)]) -> (VarMap, Net) {
    let varmap = VarMap::new();
    let net = Net::new(&varmap);
    for (name, value) in init {
        varmap.data().lock().unwrap()[name].set(value).unwrap();
    }
    (varmap, net)
}

fn trainable(varmap: &VarMap) -> Vec<(String, Var)> {
    let data = varmap.data().lock().unwrap();
    data.iter().filter(|(n, _)| !n.contains("running")).map(|(n, v)| (n.clone(), v.clone())).collect()
}

fn values(params: &[(String, Var)]) -> Vec<Vec<f32>> {
    params.iter().map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap()).collect()
}

/// How a run is split and set up.
struct Setup {
    ranks: usize,
    /// BatchNorm on batch statistics (training mode) instead of running statistics.
    batch_stats: bool,
    /// Gradient clipping (SGD with momentum and decay either way).
    clip: Option<f64>,
    /// Values per all-reduce bucket.
    bucket: usize,
}

/// Trains four steps on batches of `x`, `y` (rows = samples), each rank on its contiguous
/// share of every batch (one rank: a single process on the whole batch). Returns every rank's
/// final parameters (name order).
fn train(init: &[(String, Tensor)], x: &Tensor, y: &Tensor, setup: &Setup) -> Vec<Vec<Vec<f32>>> {
    let (ranks, steps) = (setup.ranks, 4);
    let solver = SolverConfig { base_lr: 0.02, warmup_iters: 0, clip_grad_norm: setup.clip, ..SolverConfig::default() };
    let syncs = LocalGroup::new(ranks);
    let per_rank = x.dims()[0] / ranks;
    std::thread::scope(|scope| {
        let handles: Vec<_> = syncs
            .into_iter()
            .map(|sync| {
                let solver = solver.clone();
                scope.spawn(move || {
                    let (varmap, net) = net_copy(init);
                    let mut opt = Optimizer::new(trainable(&varmap), solver, steps);
                    let start = sync.rank() * per_rank;
                    let (xs, ys) = (x.narrow(0, start, per_rank).unwrap(), y.narrow(0, start, per_rank).unwrap());
                    for it in 0..steps {
                        let grads = net.loss(&xs, &ys, setup.batch_stats).backward().unwrap();
                        // One rank: a plain single-process step, no collective at all.
                        let grads = if ranks == 1 {
                            opt.gradients(&grads).unwrap()
                        } else {
                            let local = opt.collect(&grads);
                            Gradients::new(all_reduce_gradients(&sync, opt.params(), local, setup.bucket).unwrap())
                                .unwrap()
                        };
                        opt.apply(grads, it).unwrap();
                    }
                    values(opt.params())
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

fn max_diff(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
    a.iter().flatten().zip(b.iter().flatten()).map(|(p, q)| (p - q).abs()).fold(0.0, f32::max)
}

fn problem() -> (Vec<(String, Tensor)>, Tensor, Tensor) {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let _ = Net::new(&varmap);
    // Deterministic weights and data (sines of their index), far from any optimum.
    let wave = |n: usize, phase: f32| -> Vec<f32> { (0..n).map(|i| (i as f32 * 0.37 + phase).sin()).collect() };
    let mut init: Vec<(String, Tensor)> = varmap
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(name, v)| {
            let values = if name.contains("running_var") {
                vec![1.0; v.elem_count()]
            } else {
                wave(v.elem_count(), name.len() as f32)
            };
            (name.clone(), Tensor::from_vec(values, v.shape(), &dev).unwrap())
        })
        .collect();
    init.sort_by(|a, b| a.0.cmp(&b.0));
    let x = Tensor::from_vec(wave(8 * 6, 0.5), (8, 6), &dev).unwrap();
    let y = Tensor::from_vec(wave(8 * 3, 1.5), (8, 3), &dev).unwrap();
    (init, x, y)
}

#[test]
fn n_ranks_with_batch_b_take_the_step_of_one_process_with_batch_n_b() {
    // Why it must hold: the loss is a mean over equally many samples per rank, so the mean of
    // the ranks' gradients is the gradient of the whole batch's loss, and BatchNorm normalises
    // with its running statistics here (inference mode, as with frozen BN), which do not depend
    // on how the batch is split. Then every SGD step (momentum, decay, clipping by the global
    // norm) is the same, up to the rounding of sums taken in a different order.
    let (init, x, y) = problem();
    // Without clipping (the step is proportional to the averaged gradient) and with it active
    // at every step (the clip factor depends on the global norm of the averaged gradient).
    for clip in [None, Some(0.5)] {
        let single = train(&init, &x, &y, &Setup { ranks: 1, batch_stats: false, clip, bucket: usize::MAX });
        for ranks in [2, 4] {
            // Buckets of 10 values: the parameters (48 + 8 + 8 + 8 + 24 + 3 values) span several.
            let parallel = train(&init, &x, &y, &Setup { ranks, batch_stats: false, clip, bucket: 10 });
            for rank in &parallel[1..] {
                assert_eq!(rank, &parallel[0], "{ranks} ranks: the ranks' weights differ");
            }
            let diff = max_diff(&parallel[0], &single[0]);
            assert!(
                diff <= 1e-5,
                "clip {clip:?}, {ranks} ranks of batch {} vs one of batch 8: max abs diff {diff}",
                8 / ranks
            );
        }
    }
    // The steps moved the weights by far more than the tolerance, so the comparison has teeth.
    let init_values: Vec<Vec<f32>> = init
        .iter()
        .filter(|(n, _)| !n.contains("running"))
        .map(|(_, t)| t.flatten_all().unwrap().to_vec1().unwrap())
        .collect();
    let single = train(&init, &x, &y, &Setup { ranks: 1, batch_stats: false, clip: None, bucket: usize::MAX });
    assert!(max_diff(&single[0], &init_values) > 0.05);
}

#[test]
fn with_per_rank_batch_statistics_the_update_differs() {
    // BatchNorm in training mode normalises each rank's shard with the shard's own mean and
    // variance (per-rank BN, PyTorch DDP's default): a different function of the data than
    // one process normalising the whole batch, so the two runs part ways. This is why the
    // equivalence above uses running statistics (docs/TRAINING.md, "Data-parallel training").
    let (init, x, y) = problem();
    let single = train(&init, &x, &y, &Setup { ranks: 1, batch_stats: true, clip: None, bucket: usize::MAX });
    let parallel = train(&init, &x, &y, &Setup { ranks: 2, batch_stats: true, clip: None, bucket: 10 });
    assert_eq!(parallel[0], parallel[1]);
    assert!(max_diff(&parallel[0], &single[0]) > 1e-3);
}

/// A synthetic prepared set under `dir`.
fn prepared(dir: &Path) -> std::path::PathBuf {
    let radiate = dir.join("radiate");
    let synth = radiate_synth::SynthConfig {
        sequences: 3,
        frames: 2,
        lidar_files: radiate_synth::LidarFiles::Synced,
        ..radiate_synth::SynthConfig::default()
    };
    radiate_synth::generate(&radiate, &synth).unwrap();
    let out = dir.join("prepared");
    let prep = prepare::PrepareConfig { downsample: 8, ..prepare::PrepareConfig::default() };
    prepare::prepare(&radiate, &out, &prep, &prepare::PrepareOptions::default(), &|_| {}).unwrap();
    out
}

/// A micro network (the radfuse integration tests' size) for `iterations` iterations.
fn micro_config(iterations: usize) -> TrainConfig {
    let toml = format!(
        "preset = \"tiny\"\n[backbone]\nout_channels = 16\n[backbone.input_block]\nchannels = 8\n\
         [backbone.block1]\nchannels = 16\nkernel = 3\n[backbone.block2]\nchannels = 16\nkernel = 3\n\
         [backbone.pfs]\nchannels = 16\nout_channels = 16\nkernel = 3\n[head.rpn]\npre_nms_topk_train = 200\n\
         post_nms_topk_train = 50\npre_nms_topk_test = 100\npost_nms_topk_test = 30\n[head.roi]\nfc_dim = 32\n\
         batch_size_per_image = 32\n[solver]\nschedule = \"step\"\n[data]\nbatch_size = 2\ncrop = [128, 128]\nworkers = 1\n[run]\n\
         iterations = {iterations}\ncheckpoint_period = 2\nfinal_eval = false\nlog_period = 1\n"
    );
    TrainConfig::from_toml_str(&toml).unwrap()
}

/// Runs `ranks` trainer ranks (threads) on `job`; returns each rank's final weights by name.
fn run_ranks(job: &TrainJob, ranks: usize) -> Vec<Vec<(String, Vec<f32>)>> {
    let syncs = LocalGroup::new(ranks);
    std::thread::scope(|scope| {
        let handles: Vec<_> = syncs
            .into_iter()
            .map(|sync| {
                let job = job.clone();
                scope.spawn(move || {
                    let trainer = Trainer::data_parallel(job, Box::new(sync)).unwrap();
                    let varmap = trainer.detector().varmap.clone();
                    trainer.run(&mut |_| {}).unwrap();
                    let mut weights: Vec<(String, Vec<f32>)> = varmap
                        .data()
                        .lock()
                        .unwrap()
                        .iter()
                        .map(|(n, v)| (n.clone(), v.as_tensor().flatten_all().unwrap().to_vec1().unwrap()))
                        .collect();
                    weights.sort_by(|a, b| a.0.cmp(&b.0));
                    weights
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

#[test]
fn trainer_ranks_stay_identical_write_through_rank_0_and_resume_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let data = prepared(dir.path());
    let job = |out: &str, start: Start| TrainJob {
        data: vec![data.clone()],
        start,
        out: dir.path().join(out),
        device: Device::Cpu,
    };
    let new = |iterations| Start::New { config: Box::new(micro_config(iterations)), force: false, init: None };

    // Four iterations in one go.
    let whole = run_ranks(&job("whole", new(4)), 2);
    assert_eq!(whole[0], whole[1], "the ranks' weights and BatchNorm statistics differ");
    let log = std::fs::read_to_string(dir.path().join("whole/metrics.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 4, "one metrics line per iteration, written once:\n{log}");
    let ckpt = detector::Checkpoint::open(&dir.path().join("whole")).unwrap();
    assert_eq!(ckpt.state.iteration, 4);

    // Two, then resumed to four: the same weights, bit for bit.
    run_ranks(&job("split", new(2)), 2);
    let resumed = run_ranks(&job("split", Start::Resume { iterations: Some(4) }), 2);
    assert_eq!(resumed[0], whole[0], "a resumed data-parallel run differs from an uninterrupted one");

    // A batch that does not split evenly is refused, naming the field.
    let syncs = LocalGroup::new(3);
    let errors: Vec<String> = std::thread::scope(|scope| {
        let handles: Vec<_> = syncs
            .into_iter()
            .map(|sync| {
                let job = job("odd", new(2));
                scope.spawn(move || Trainer::data_parallel(job, Box::new(sync)).err().map(|e| e.to_string()))
            })
            .collect();
        handles.into_iter().filter_map(|h| h.join().unwrap()).collect()
    });
    assert!(errors.iter().any(|e| e.contains("data.batch_size = 2")), "{errors:?}");
}
