//! Integration tests of the network: every fusion mode builds and runs forward and backward,
//! the analytic parameter counts equal the VarMap's, the attention gate is in (0, 1), input
//! mistakes are errors, and a safetensors round trip (BatchNorm statistics included) reproduces
//! the outputs exactly.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use fusion_net::config::{Block1Config, Block2Config, InputBlockConfig, InputConfig, PfsConfig};
use fusion_net::net::AttentionGate;
use fusion_net::{Fusion, FusionNet, FusionNetConfig, PfsMerge, block_summaries, trainable_vars};

/// Smaller than `tiny`: 64x64 input, 4x4 features, widths 8-16, so each case takes milliseconds.
fn test_config(fusion: Fusion) -> FusionNetConfig {
    FusionNetConfig {
        fusion,
        input: InputConfig { height: 64, width: 64, ..InputConfig::default() },
        input_block: InputBlockConfig { channels: 8, ..InputBlockConfig::default() },
        block1: Block1Config { channels: 12, depth: 2, kernel: 3 },
        block2: Block2Config { channels: 16, depth: 2, kernel: 4 },
        pfs: PfsConfig { channels: 16, out_channels: 20, depth: 2, kernel: 3, ..PfsConfig::default() },
        out_channels: 24,
        ..FusionNetConfig::default()
    }
}

fn build(cfg: &FusionNetConfig) -> (VarMap, FusionNet) {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let net = FusionNet::new(cfg, vb).unwrap();
    (varmap, net)
}

fn inputs(b: usize, h: usize, w: usize) -> (Tensor, Tensor) {
    let radar = Tensor::rand(0f32, 255f32, (b, 3, h, w), &Device::Cpu).unwrap();
    let bev = Tensor::rand(0f32, 255f32, (b, 3, h, w), &Device::Cpu).unwrap();
    (radar, bev)
}

const MODES: [Fusion; 5] = [Fusion::RadarOnly, Fusion::Early, Fusion::Late, Fusion::Mid, Fusion::LidarOnly];

#[test]
fn every_fusion_mode_runs_forward_and_backward() {
    for fusion in MODES {
        let cfg = test_config(fusion);
        let (varmap, net) = build(&cfg);
        let (radar, bev) = inputs(2, 64, 64);
        let out = net.forward_t(&radar, Some(&bev), true).unwrap();
        assert_eq!(out.dims(), [2, 24, 4, 4], "{fusion:?}");
        assert_eq!((net.out_channels(), net.stride(), net.input_size()), (24, 16, (64, 64)));
        let grads = out.sqr().unwrap().mean_all().unwrap().backward().unwrap();
        let vars = trainable_vars(&varmap);
        assert!(!vars.is_empty());
        for var in &vars {
            let grad =
                grads.get(var.as_tensor()).unwrap_or_else(|| panic!("{fusion:?}: a trainable var has no gradient"));
            let norm = grad.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(norm.is_finite(), "{fusion:?}: non-finite gradient");
        }
        // No gradient flows into the (detached) input images.
        assert!(grads.get(&radar).is_none() && grads.get(&bev).is_none());
        let eval = net.forward_t(&radar, Some(&bev), false).unwrap();
        assert_eq!(eval.dims(), [2, 24, 4, 4]);
    }
}

#[test]
fn pfs_merge_variants_and_unshared_weights_run() {
    for (merge, shared, residual) in
        [(PfsMerge::Mean, true, false), (PfsMerge::Concat, true, true), (PfsMerge::Sum, false, true)]
    {
        let mut cfg = test_config(Fusion::Mid);
        cfg.pfs.merge = merge;
        cfg.pfs.shared_weights = shared;
        cfg.residual = residual;
        let (_varmap, net) = build(&cfg);
        let (radar, bev) = inputs(1, 64, 64);
        let out = net.forward_t(&radar, Some(&bev), true).unwrap();
        out.sum_all().unwrap().backward().unwrap();
        assert_eq!(out.dims(), [1, 24, 4, 4]);
    }
}

/// Trainable parameters per block prefix and in total: analytic (summary) vs the VarMap.
fn check_param_counts(cfg: &FusionNetConfig) {
    let (varmap, _net) = build(cfg);
    let data = varmap.data().lock().unwrap();
    let count = |prefix: &str| -> usize {
        data.iter()
            .filter(|(name, _)| name.starts_with(&format!("{prefix}.")))
            .filter(|(name, _)| !(name.ends_with(".running_mean") || name.ends_with(".running_var")))
            .map(|(_, var)| var.as_tensor().elem_count())
            .sum()
    };
    let rows = block_summaries(cfg);
    for row in &rows {
        assert_eq!(row.params, count(&row.name), "{:?}: block {}", cfg.fusion, row.name);
    }
    // Every variable belongs to some block of the table.
    for name in data.keys() {
        assert!(rows.iter().any(|r| name.starts_with(&format!("{}.", r.name))), "{name} is in no block");
    }
    drop(data);
    let total_trainable: usize = trainable_vars(&varmap).iter().map(|v| v.as_tensor().elem_count()).sum();
    assert_eq!(rows.iter().map(|r| r.params).sum::<usize>(), total_trainable, "{:?}", cfg.fusion);
}

#[test]
fn analytic_params_match_the_varmap() {
    for fusion in MODES {
        check_param_counts(&test_config(fusion));
    }
    let mut cfg = test_config(Fusion::Late);
    cfg.pfs.merge = PfsMerge::Concat;
    cfg.pfs.shared_weights = false;
    check_param_counts(&cfg);
    check_param_counts(&FusionNetConfig::tiny());
    check_param_counts(&FusionNetConfig::paper());
}

#[test]
fn attention_gate_is_in_zero_one_with_one_channel() {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let gate = AttentionGate::new(6, 2, vb).unwrap();
    let x_r = (Tensor::randn(0f32, 1f32, (2, 6, 5, 7), &Device::Cpu).unwrap() * 50.0).unwrap();
    let x_l = (Tensor::randn(0f32, 1f32, (2, 6, 5, 7), &Device::Cpu).unwrap() * 50.0).unwrap();
    let alpha = gate.alpha(&x_r, &x_l).unwrap();
    assert_eq!(alpha.dims(), [2, 1, 5, 7]);
    let values = alpha.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert!(values.iter().all(|a| *a >= 0.0 && *a <= 1.0), "{values:?}");
    // Large inputs may saturate the sigmoid to exactly 0 or 1 in f32 (Candle's init is
    // unseeded); small ones keep the logits near the bias, strictly inside (0, 1).
    let small = gate.alpha(&(&x_r * 1e-3).unwrap(), &(&x_l * 1e-3).unwrap()).unwrap();
    let small = small.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert!(small.iter().all(|a| *a > 0.0 && *a < 1.0), "{small:?}");
    // The gated output is x_r * (1 + alpha).
    let out = gate.forward(&x_r, &x_l).unwrap();
    let expected = x_r.broadcast_mul(&(alpha + 1.0).unwrap()).unwrap();
    let diff = (out - expected).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert!(diff < 1e-4, "{diff}");
}

#[test]
fn input_mistakes_are_errors() {
    let (_varmap, net) = build(&test_config(Fusion::Mid));
    let (radar, bev) = inputs(1, 64, 64);
    let err = net.forward_t(&radar, None, false).unwrap_err().to_string();
    assert!(err.contains("needs a Lidar BEV"), "{err}");
    let (small, _) = inputs(1, 64, 48);
    assert!(net.forward_t(&radar, Some(&small), false).unwrap_err().to_string().contains("shape"));
    let (odd, odd_bev) = inputs(1, 60, 64);
    assert!(net.forward_t(&odd, Some(&odd_bev), false).unwrap_err().to_string().contains("multiples of 16"));
    let two = Tensor::zeros((1, 2, 64, 64), DType::F32, &Device::Cpu).unwrap();
    assert!(net.forward_t(&two, Some(&bev), false).unwrap_err().to_string().contains("channels"));
    // A grey (B, 1, H, W) radar image is replicated to 3 channels: same output as replicating by hand.
    let grey = radar.narrow(1, 0, 1).unwrap();
    let by_hand = Tensor::cat(&[&grey, &grey, &grey], 1).unwrap();
    let a = net.forward_t(&grey, Some(&bev), false).unwrap();
    let b = net.forward_t(&by_hand, Some(&bev), false).unwrap();
    let diff = (a - b).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert_eq!(diff, 0.0);
    // u8 inputs are accepted.
    let radar_u8 = radar.to_dtype(DType::U8).unwrap();
    let bev_u8 = bev.to_dtype(DType::U8).unwrap();
    assert_eq!(net.forward_t(&radar_u8, Some(&bev_u8), false).unwrap().dims(), [1, 24, 4, 4]);
}

#[test]
fn safetensors_round_trip_keeps_outputs_and_batchnorm_statistics() {
    let cfg = test_config(Fusion::Mid);
    let (varmap, net) = build(&cfg);
    let (radar, bev) = inputs(2, 64, 64);
    // Two training forwards move the BatchNorm running statistics away from (0, 1).
    for _ in 0..2 {
        net.forward_t(&radar, Some(&bev), true).unwrap();
    }
    let mean = varmap.data().lock().unwrap()["radar.input.bn.running_mean"].as_tensor().to_vec1::<f32>().unwrap();
    assert!(mean.iter().any(|m| m.abs() > 1e-3), "running mean not updated: {mean:?}");
    let before = net.forward_t(&radar, Some(&bev), false).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("net.safetensors");
    varmap.save(&path).unwrap();
    let (mut loaded_map, _) = build(&cfg);
    loaded_map.load(&path).unwrap();
    let vb = VarBuilder::from_varmap(&loaded_map, DType::F32, &Device::Cpu);
    let loaded = FusionNet::new(&cfg, vb).unwrap();
    let after = loaded.forward_t(&radar, Some(&bev), false).unwrap();
    let diff = (before - after).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
    assert_eq!(diff, 0.0, "outputs differ after save/load");
    let loaded_mean =
        loaded_map.data().lock().unwrap()["radar.input.bn.running_mean"].as_tensor().to_vec1::<f32>().unwrap();
    assert_eq!(loaded_mean, mean);
}

#[test]
fn single_modality_modes_ignore_the_other_input() {
    for (fusion, change_radar) in [(Fusion::RadarOnly, false), (Fusion::LidarOnly, true)] {
        let (_varmap, net) = build(&test_config(fusion));
        let (radar, bev) = inputs(1, 64, 64);
        let before = net.forward_t(&radar, Some(&bev), false).unwrap();
        let (radar2, bev2) = if change_radar {
            (radar.ones_like().unwrap().affine(255.0, 0.0).unwrap(), bev)
        } else {
            (radar, bev.zeros_like().unwrap())
        };
        let after = net.forward_t(&radar2, Some(&bev2), false).unwrap();
        let diff = (before - after).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(diff, 0.0, "{fusion:?} reads the input it should ignore");
    }
}

#[test]
fn gate_maps_are_the_mid_gates_and_absent_elsewhere() {
    let (_varmap, net) = build(&test_config(Fusion::Mid));
    let (radar, bev) = inputs(2, 64, 64);
    let (a1, a2) = net.gate_maps(&radar, &bev).unwrap().expect("mid fusion has gates");
    assert_eq!((a1.dims(), a2.dims()), ([2, 1, 4, 4].as_slice(), [2, 1, 4, 4].as_slice()));
    for a in [a1, a2] {
        let v = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // Sigmoid gates; with Candle's unseeded init a logit can be large enough that f32
        // rounds the gate to exactly 0 or 1, so the bounds are closed.
        assert!(v.iter().all(|x| (0.0..=1.0).contains(x)), "{v:?}");
    }
    let (_varmap, late) = build(&test_config(Fusion::Late));
    assert!(late.gate_maps(&radar, &bev).unwrap().is_none());
}

/// Recomputation (`recompute = true`) gives the same outputs, the same gradient for every
/// trainable variable and the same BatchNorm running statistics as the plain forward, on a net
/// with the same weights, for the plain, residual and concatenating-PFS variants, with the 1x1
/// products kept and replayed (the default) and recomputed (`recompute_products`), at batch 2
/// and at batch 1 (where the 1x1 convolution is Candle's matmul).
#[test]
fn recomputation_gives_the_same_gradients_and_statistics() {
    let cases = [
        (false, PfsMerge::Sum, false, 2),
        (true, PfsMerge::Sum, false, 2),
        (false, PfsMerge::Concat, false, 2),
        (false, PfsMerge::Sum, true, 2),
        (false, PfsMerge::Concat, true, 1),
        (true, PfsMerge::Sum, false, 1),
    ];
    for (residual, merge, recompute_products, batch) in cases {
        let mut cfg = test_config(Fusion::Mid);
        cfg.residual = residual;
        cfg.pfs.merge = merge;
        let (plain_map, plain) = build(&cfg);
        let (ckpt_map, ckpt) = build(&FusionNetConfig { recompute: true, recompute_products, ..cfg.clone() });
        for (name, var) in ckpt_map.data().lock().unwrap().iter() {
            var.set(plain_map.data().lock().unwrap()[name].as_tensor()).unwrap();
        }
        let (radar, bev) = inputs(batch, 64, 64);
        let weight = Tensor::rand(-1f32, 1f32, (batch, 24, 4, 4), &Device::Cpu).unwrap();
        let run = |net: &FusionNet| {
            let out = net.forward_t(&radar, Some(&bev), true).unwrap();
            let grads = (&out * &weight).unwrap().sum_all().unwrap().backward().unwrap();
            (out, grads)
        };
        let (out_a, grads_a) = run(&plain);
        let replayed = fusion_net::recompute::replayed_products();
        let (out_b, grads_b) = run(&ckpt);
        // Two 1x1 products per block-II unit and two (three with the concatenating merge) per
        // PFS unit, in both branches, replayed unless `recompute_products`.
        let per_pfs = if merge == PfsMerge::Concat { 3 } else { 2 };
        let expected = if recompute_products { 0 } else { 2 * (2 * cfg.block2.depth + per_pfs * cfg.pfs.depth) };
        assert_eq!(fusion_net::recompute::replayed_products() - replayed, expected, "products replayed");
        let diff = |a: &Tensor, b: &Tensor| {
            (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
        };
        assert!(diff(&out_a, &out_b) < 1e-5, "output {}", diff(&out_a, &out_b));
        let (a_vars, b_vars) = (plain_map.data().lock().unwrap(), ckpt_map.data().lock().unwrap());
        let mut checked = 0;
        for (name, a) in a_vars.iter() {
            let b = &b_vars[name];
            if name.ends_with("running_mean") || name.ends_with("running_var") {
                assert!(diff(a.as_tensor(), b.as_tensor()) < 1e-6, "{name}: running statistics differ");
                continue;
            }
            let (ga, gb) = (grads_a.get(a.as_tensor()).unwrap(), grads_b.get(b.as_tensor()).unwrap());
            let scale = ga.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap().max(1e-3);
            assert!(diff(ga, gb) / scale < 1e-4, "{name}: gradient differs by {} (scale {scale})", diff(ga, gb));
            checked += 1;
        }
        // Block II and PFS weights are among them (they are the recomputed units).
        assert!(a_vars.keys().any(|k| k.contains("pfs.1.pw2")) && checked > 40, "{checked}");
    }
}
