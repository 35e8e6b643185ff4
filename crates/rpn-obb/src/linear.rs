//! A fully connected layer whose backward holds one weight-sized buffer where Candle's graph
//! form holds several: the box head's fc1 (1024 x 50,225 for the paper, 206 MB).
//!
//! candle-nn's `Linear` is `x.matmul(w.t())`: its backward makes the weight gradient of the
//! transposed view (a product, a zero-initialised sum and the sum), keeps that sum in the
//! gradient store until the transpose node is reached, then makes a second zero-initialised sum
//! for the weight itself. At the paper's scale four or five 206 MB buffers were alive together
//! for seconds, the peak of a recomputing training step. [`linear`] computes the same forward
//! product and gives the weight its gradient directly from a custom op (the same product,
//! transposed), so Candle's store adds it once. The same f32 products as the graph form, so
//! the same output and input and weight gradients (tested); the bias is `tensor_ops::add_bias`,
//! whose gradient is summed in f64 (equal to f32 rounding).

use candle_core::{CpuStorage, CustomOp2, DType, Layout, Shape, Tensor, bail};
use candle_nn::Linear;

/// `x w^T + b` for `x`: `(R, D_in)` and `layer`'s weight `(D_out, D_in)`. Returns `(R, D_out)`.
/// On the CPU in f32 through the custom op; elsewhere (and for other ranks) candle-nn's forward.
pub fn linear(layer: &Linear, x: &Tensor) -> candle_core::Result<Tensor> {
    let w = layer.weight();
    if !(x.device().is_cpu() && x.dtype() == DType::F32 && w.dtype() == DType::F32 && x.rank() == 2) {
        return candle_core::Module::forward(layer, x);
    }
    // The product without a graph; the op only attaches the gradients.
    let y = x.detach().matmul(&w.detach().t()?)?;
    let out = x.apply_op2(w, LinearGrad { y })?;
    match layer.bias() {
        Some(b) => tensor_ops::add_bias(&out, b, 1),
        None => Ok(out),
    }
}

/// Returns the precomputed product `y` and routes gradients to `x` and the weight.
struct LinearGrad {
    y: Tensor,
}

impl CustomOp2 for LinearGrad {
    fn name(&self) -> &'static str {
        "linear-grad"
    }

    fn cpu_fwd(
        &self,
        _s1: &CpuStorage,
        _l1: &Layout,
        _s2: &CpuStorage,
        _l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let y = self.y.contiguous()?;
        let (storage, layout) = y.storage_and_layout();
        let candle_core::Storage::Cpu(cpu) = &*storage else { bail!("linear: the product is not on the CPU") };
        let data = tensor_ops::f32_slice("linear", cpu, layout, "the product")?.to_vec();
        Ok((CpuStorage::F32(data), y.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        // The graph form's products: d(x) = g (w^T)^T, d(w^T) = x^T g, then d(w) = d(w^T)^T.
        let grad = grad.detach();
        let dx = grad.matmul(w)?;
        let dw = x.detach().t()?.matmul(&grad)?.t()?;
        Ok((Some(dx), Some(dw)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// Output and the input and weight gradients equal candle-nn's `Linear` bit for bit, the
    /// bias gradient (an f64 sum here, f32 there) to f32 rounding.
    #[test]
    fn equals_candle_nn_linear() {
        let dev = Device::Cpu;
        for (r, d_in, d_out) in [(5, 7, 3), (130, 200, 70)] {
            let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (r, d_in), &dev).unwrap()).unwrap();
            let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (d_out, d_in), &dev).unwrap()).unwrap();
            let b = Var::from_tensor(&Tensor::randn(0f32, 1.0, d_out, &dev).unwrap()).unwrap();
            let layer = Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone()));
            let up = Tensor::randn(0f32, 1.0, (r, d_out), &dev).unwrap();
            let reference = candle_core::Module::forward(&layer, x.as_tensor()).unwrap();
            let ours = linear(&layer, x.as_tensor()).unwrap();
            let same = |a: &Tensor, b: &Tensor| {
                assert_eq!(a.dims(), b.dims());
                let (a, b) = (
                    a.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                    b.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                );
                assert!(
                    a.iter().zip(&b).all(|(p, q)| p.to_bits() == q.to_bits()),
                    "differs at shape {r}x{d_in}x{d_out}"
                );
            };
            same(&ours, &reference);
            let g_ref = (&reference * &up).unwrap().relu().unwrap().sum_all().unwrap().backward().unwrap();
            let g = (&ours * &up).unwrap().relu().unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &w] {
                same(g.get(v.as_tensor()).unwrap(), g_ref.get(v.as_tensor()).unwrap());
            }
            let (db, db_ref) = (
                g.get(b.as_tensor()).unwrap().to_vec1::<f32>().unwrap(),
                g_ref.get(b.as_tensor()).unwrap().to_vec1::<f32>().unwrap(),
            );
            for (p, q) in db.iter().zip(&db_ref) {
                assert!((p - q).abs() <= 1e-5 * (1.0 + q.abs()), "bias gradient {p} against {q} at {r}x{d_in}x{d_out}");
            }
        }
    }
}
