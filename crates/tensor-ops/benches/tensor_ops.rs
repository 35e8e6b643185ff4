//! Criterion benchmarks of the shared ops against Candle's graph form they replace: forward and
//! backward of a channel bias on a `tiny` training step's map and rows, of the batch-2 1x1
//! convolution's product and of ReLU (`cargo bench -p tensor-ops`; docs/BENCHMARKS.md).

use candle_core::{Device, Tensor, Var};
use criterion::{Criterion, criterion_group, criterion_main};

fn fwd_bwd(c: &mut Criterion) {
    let dev = Device::Cpu;
    let mut g = c.benchmark_group("add_bias_fwd_bwd");
    // A block's map at batch 2 and 384x384 crops, and the RPN convolution's rows.
    for (name, shape, dim) in [("map_2x128x24x24", vec![2, 128, 24, 24], 1), ("rows_1152x128", vec![1152, 128], 1)] {
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, shape.as_slice(), &dev).unwrap()).unwrap();
        let bias = Var::from_tensor(&Tensor::randn(0f32, 1.0, shape[dim], &dev).unwrap()).unwrap();
        let mut bshape = vec![1; shape.len()];
        bshape[dim] = shape[dim];
        g.bench_function(format!("{name}/broadcast_add"), |b| {
            b.iter(|| {
                let y = x.as_tensor().broadcast_add(&bias.as_tensor().reshape(bshape.as_slice()).unwrap()).unwrap();
                y.sum_all().unwrap().backward().unwrap()
            })
        });
        g.bench_function(format!("{name}/add_bias"), |b| {
            b.iter(|| {
                let y = tensor_ops::add_bias(x.as_tensor(), bias.as_tensor(), dim).unwrap();
                y.sum_all().unwrap().backward().unwrap()
            })
        });
    }
    g.finish();

    let mut g = c.benchmark_group("shared_weight_matmul_fwd_bwd");
    // Block I's 1x1 convolution at batch 2 (64 -> 64 channels, 24x24), and the fusion's
    // 256 -> 128.
    for (bsz, m, k, n) in [(2usize, 64usize, 64usize, 576usize), (2, 128, 256, 576)] {
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (bsz, k, n), &dev).unwrap()).unwrap();
        let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (m, k), &dev).unwrap()).unwrap();
        let name = format!("b{bsz}_{m}x{k}x{n}");
        g.bench_function(format!("{name}/broadcast_matmul"), |b| {
            b.iter(|| w.as_tensor().broadcast_matmul(x.as_tensor()).unwrap().sum_all().unwrap().backward().unwrap())
        });
        g.bench_function(format!("{name}/shared_weight_matmul"), |b| {
            b.iter(|| {
                tensor_ops::shared_weight_matmul(w.as_tensor(), x.as_tensor())
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap()
            })
        });
    }
    g.finish();

    let mut g = c.benchmark_group("relu_fwd_bwd");
    // A block's map at batch 2 and 384x384 crops, and the box head's fc1 output (256 RoIs).
    for (name, shape) in [("map_2x128x24x24", vec![2, 128, 24, 24]), ("rows_256x256", vec![256, 256])] {
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, shape.as_slice(), &dev).unwrap()).unwrap();
        g.bench_function(format!("{name}/candle_relu"), |b| {
            b.iter(|| x.as_tensor().relu().unwrap().sum_all().unwrap().backward().unwrap())
        });
        g.bench_function(format!("{name}/relu"), |b| {
            b.iter(|| tensor_ops::relu(x.as_tensor()).unwrap().sum_all().unwrap().backward().unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, fwd_bwd);
criterion_main!(benches);
