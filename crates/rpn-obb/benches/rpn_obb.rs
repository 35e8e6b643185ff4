//! Criterion benches for rpn-obb's hot paths: rotated IoU through the shared
//! `coco_eval::obb::iou_rotated` (the pre-speed-up path is measured at commit 56f57bc, see
//! docs/BENCHMARKS.md),
//! rotated NMS (fast grid path and the naive all-pairs path it replaces) and ROIAlignRotated
//! (custom op and the Candle-op reference, and at the paper's size the channels-last forward
//! against the per-plane gather it replaced; with the `cuda` feature also on GPU 0) and the RPN's
//! 3x3 convolution at the paper's size (per-image matmul on the im2col columns against the
//! permuted-columns path it replaces). Numbers and commands: docs/BENCHMARKS.md.

use std::hint::black_box;

use candle_core::{Device, Tensor, Var};
use coco_eval::obb::iou_rotated;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rpn_obb::Obb;
use rpn_obb::nms::{nms_rotated, nms_rotated_naive, nms_rotated_top};
use rpn_obb::roi_align::{RoiAlignConfig, roi_align_rotated, roi_align_rotated_composed};

/// Proposal-like boxes: clusters around 60 objects on a 1152 x 1152 radar image, jittered in
/// centre, size and angle, with random scores.
fn proposals(n: usize, seed: u64) -> (Vec<Obb>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let objects: Vec<Obb> = (0..60)
        .map(|_| {
            Obb::new(
                rng.random_range(0.0..1152.0),
                rng.random_range(0.0..1152.0),
                rng.random_range(10.0..40.0),
                rng.random_range(20.0..80.0),
                rng.random_range(-180.0..180.0),
            )
        })
        .collect();
    let boxes = (0..n)
        .map(|_| {
            let o = objects[rng.random_range(0..objects.len())];
            Obb::new(
                o.cx + rng.random_range(-12.0..12.0),
                o.cy + rng.random_range(-12.0..12.0),
                o.w * rng.random_range(0.6..1.6),
                o.h * rng.random_range(0.6..1.6),
                o.angle + rng.random_range(-30.0..30.0),
            )
        })
        .collect();
    let scores = (0..n).map(|_| rng.random_range(0.0..1.0)).collect();
    (boxes, scores)
}

fn bench_iou(c: &mut Criterion) {
    let mut g = c.benchmark_group("rotated_iou");
    // Overlapping pairs (the expensive case: the polygon intersection always runs). With 1000
    // pairs repeated the branch predictor learns much of the sequence; 10000 are closer to
    // first-sight cost.
    for n in [1000usize, 10_000] {
        let (boxes, _) = proposals(2 * n, 1);
        let pairs: Vec<(Obb, Obb)> = boxes
            .chunks(2)
            .map(|p| (p[0], Obb::new(p[0].cx + 3.0, p[0].cy - 2.0, p[1].w, p[1].h, p[1].angle)))
            .collect();
        g.throughput(Throughput::Elements(pairs.len() as u64));
        g.bench_function(format!("overlapping_pairs/n{n}"), |b| {
            b.iter(|| pairs.iter().map(|(x, y)| iou_rotated(black_box(x), black_box(y))).sum::<f32>())
        });
    }
    g.finish();
}

fn bench_nms(c: &mut Criterion) {
    let mut g = c.benchmark_group("rotated_nms");
    g.sample_size(10);
    for n in [2000usize, 12000] {
        let (boxes, scores) = proposals(n, 2);
        g.bench_function(format!("n{n}"), |b| b.iter(|| nms_rotated(black_box(&boxes), black_box(&scores), 0.7)));
    }
    let (boxes, scores) = proposals(2000, 2);
    g.bench_function("naive/n2000", |b| b.iter(|| nms_rotated_naive(black_box(&boxes), black_box(&scores), 0.7)));
    // The RPN's training call (`tiny`): 2000 proposals, the first 500 kept, against the full
    // pass cut to 500 afterwards (main before `nms_rotated_top`).
    g.bench_function("n2000_then_first500", |b| {
        b.iter(|| nms_rotated(black_box(&boxes), black_box(&scores), 0.7).into_iter().take(500).collect::<Vec<_>>())
    });
    g.bench_function("top500/n2000", |b| b.iter(|| nms_rotated_top(black_box(&boxes), black_box(&scores), 0.7, 500)));
    g.finish();
}

fn roi_inputs() -> (Tensor, Tensor) {
    let dev = Device::Cpu;
    let features = Tensor::randn(0f32, 1.0, (1, 256, 72, 72), &dev).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (boxes, _) = proposals(512, 4);
    let rois: Vec<f32> =
        boxes.iter().flat_map(|b| [0.0, b.cx, b.cy, b.w, b.h, b.angle + rng.random_range(-1.0..1.0)]).collect();
    (features, Tensor::from_vec(rois, (512, 6), &dev).unwrap())
}

fn bench_roi_align(c: &mut Criterion) {
    let (features, rois) = roi_inputs();
    let cfg = RoiAlignConfig::default();
    let scale = 1.0 / 16.0;
    let mut g = c.benchmark_group("roi_align_rotated");
    g.sample_size(10);
    g.bench_function("fwd/custom/c256_72x72_r512", |b| {
        b.iter(|| roi_align_rotated(&features, &rois, scale, cfg).unwrap())
    });
    g.bench_function("fwd/composed/c256_72x72_r512", |b| {
        b.iter(|| roi_align_rotated_composed(&features, &rois, scale, cfg).unwrap())
    });
    let var = Var::from_tensor(&features).unwrap();
    g.bench_function("fwd_bwd/custom/c256_72x72_r512", |b| {
        b.iter(|| {
            let out = roi_align_rotated(var.as_tensor(), &rois, scale, cfg).unwrap();
            out.sum_all().unwrap().backward().unwrap()
        })
    });
    g.bench_function("fwd_bwd/composed/c256_72x72_r512", |b| {
        b.iter(|| {
            let out = roi_align_rotated_composed(var.as_tensor(), &rois, scale, cfg).unwrap();
            out.sum_all().unwrap().backward().unwrap()
        })
    });
    g.finish();
}

/// ROIAlignRotated's CPU forward at the paper's inference size: the fused `(1, 1024, 72, 72)`
/// map, 1000 test proposals, 7 x 7 bins of 2 x 2 samples (`sampling_ratio = 2`), on host
/// slices: channels last (the custom op's path) against the per-plane gather it replaced.
fn bench_roi_align_paper(c: &mut Criterion) {
    use rpn_obb::roi_align::{forward_cpu, forward_cpu_planar};
    let dims = (1, 1024, 72, 72);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let features: Vec<f32> = (0..dims.1 * dims.2 * dims.3).map(|_| rng.random_range(-1.0..1.0)).collect();
    let (boxes, _) = proposals(1000, 6);
    let rois: Vec<f32> = boxes.iter().flat_map(|b| [0.0, b.cx, b.cy, b.w, b.h, b.angle]).collect();
    let cfg = RoiAlignConfig { pooled: 7, sampling_ratio: 2 };
    let mut g = c.benchmark_group("roi_align_rotated");
    g.sample_size(10);
    g.bench_function("fwd/channels_last/c1024_72x72_r1000", |b| {
        b.iter(|| forward_cpu(black_box(&features), &rois, dims, 1.0 / 16.0, cfg).unwrap())
    });
    g.bench_function("fwd/planar/c1024_72x72_r1000", |b| {
        b.iter(|| forward_cpu_planar(black_box(&features), &rois, dims, 1.0 / 16.0, cfg).unwrap())
    });
    g.finish();
}

/// The RPN head's 3x3 convolution on the paper's fused map, `(1, 1024, 72, 72)` into 1024
/// channels (98 GFLOP): the per-image matmul on the im2col columns (since the custom op of
/// `rpn_obb::conv3x3`, on slabs of rows) and the permuted-columns path it replaced.
fn bench_rpn_conv(c: &mut Criterion) {
    use rpn_obb::rpn::{conv3x3_rows, conv3x3_rows_permuted};
    let dev = Device::Cpu;
    let x = Tensor::randn(0f32, 1.0, (1, 1024, 72, 72), &dev).unwrap();
    let w = (Tensor::randn(0f32, 1.0, (1024, 1024, 3, 3), &dev).unwrap() * 0.01).unwrap();
    let bias = Tensor::zeros(1024, candle_core::DType::F32, &dev).unwrap();
    let mut g = c.benchmark_group("rpn_conv3x3");
    g.sample_size(10);
    g.bench_function("per_image_matmul/b1_c1024_72x72", |b| {
        b.iter(|| black_box(conv3x3_rows(&x, &w, Some(&bias)).unwrap()))
    });
    g.bench_function("permuted_columns/b1_c1024_72x72", |b| {
        b.iter(|| black_box(conv3x3_rows_permuted(&x, &w, Some(&bias)).unwrap()))
    });
    g.finish();
}

fn bench_head(c: &mut Criterion) {
    use candle_nn::{VarBuilder, VarMap};
    use rpn_obb::{HeadConfig, ImageTargets, OrientedHead};
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, candle_core::DType::F32, &dev);
    let head = OrientedHead::new(HeadConfig::default(), 256, 16, vb).unwrap();
    let features = Var::from_tensor(&Tensor::randn(0f32, 1.0, (1, 256, 72, 72), &dev).unwrap()).unwrap();
    let (boxes, _) = proposals(40, 5);
    let targets = vec![ImageTargets { classes: vec![0; boxes.len()], boxes }];
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut g = c.benchmark_group("head");
    g.sample_size(10);
    g.bench_function("loss_fwd_bwd/b1_c256_72x72", |b| {
        b.iter(|| {
            head.loss(features.as_tensor(), None, (1152, 1152), &targets, &mut rng).unwrap().total.backward().unwrap()
        })
    });
    g.bench_function("detect/b1_c256_72x72", |b| {
        b.iter(|| head.detect(features.as_tensor(), None, (1152, 1152)).unwrap())
    });
    g.finish();
}

/// ROIAlignRotated on CUDA (`cuda` feature, GPU 0) at the paper's RoI stage: (4, 1024, 72, 72)
/// features at stride 16, 128 RoIs per image. Each iteration ends with a device synchronisation.
/// Run alone with `-- roi_align_rotated_cuda` (xtask/gpu/gpu_check.py does).
#[cfg(feature = "cuda")]
fn bench_roi_align_cuda(c: &mut Criterion) {
    let dev = Device::new_cuda(0).expect("a CUDA device");
    let features = Tensor::randn(0f32, 1.0, (4, 1024, 72, 72), &dev).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut rois = Vec::new();
    for img in 0..4 {
        let (boxes, _) = proposals(128, 10 + img);
        for b in &boxes {
            rois.extend([img as f32, b.cx, b.cy, b.w, b.h, b.angle + rng.random_range(-1.0..1.0)]);
        }
    }
    let rois = Tensor::from_vec(rois, (512, 6), &dev).unwrap();
    let cfg = RoiAlignConfig::default();
    let scale = 1.0 / 16.0;
    let sync = || dev.synchronize().unwrap();
    let var = Var::from_tensor(&features).unwrap();
    let mut g = c.benchmark_group("roi_align_rotated_cuda");
    g.sample_size(10);
    g.bench_function("fwd/custom/b4_c1024_72x72_r512", |b| {
        b.iter(|| {
            let out = roi_align_rotated(&features, &rois, scale, cfg).unwrap();
            sync();
            out
        })
    });
    for (name, composed) in [("custom", false), ("composed", true)] {
        g.bench_function(format!("fwd_bwd/{name}/b4_c1024_72x72_r512"), |b| {
            b.iter(|| {
                let out = if composed {
                    roi_align_rotated_composed(var.as_tensor(), &rois, scale, cfg).unwrap()
                } else {
                    roi_align_rotated(var.as_tensor(), &rois, scale, cfg).unwrap()
                };
                let grads = out.sum_all().unwrap().backward().unwrap();
                sync();
                grads
            })
        });
    }
    g.finish();
}

#[cfg(not(feature = "cuda"))]
criterion_group!(benches, bench_iou, bench_nms, bench_roi_align, bench_roi_align_paper, bench_rpn_conv, bench_head);
#[cfg(feature = "cuda")]
criterion_group!(
    benches,
    bench_iou,
    bench_nms,
    bench_roi_align,
    bench_roi_align_paper,
    bench_rpn_conv,
    bench_head,
    bench_roi_align_cuda
);
criterion_main!(benches);
