//! The `paper` detector's detections with the fused BatchNorm inference op against candle-nn's
//! element-wise BatchNorm layers (`fusion_net::batch_norm::with_reference_layers`): the fusion
//! must not change what `radfuse eval` and `radfuse detect` report, beyond float rounding.

use candle_core::Device;
use trainer::TrainConfig;

#[test]
fn paper_detections_are_the_same_with_and_without_the_fused_batch_norm() -> Result<(), Box<dyn std::error::Error>> {
    let mut cfg = TrainConfig::from_name_or_path("paper")?.model();
    // The head has no BatchNorm: 100 RoIs instead of 1000 keep the test light without leaving
    // anything the fusion touches out.
    cfg.head.rpn.post_nms_topk_test = 100;
    let det = detector::Detector::new(&cfg, 3, &Device::Cpu)?;
    // A 128x128 frame (8x8 features): every layer of the paper network, at a test's cost.
    let (h, w) = (128, 128);
    let radar: Vec<u8> = (0..h * w).map(|i| ((i * 7919 + i / w * 31) % 251) as u8).collect();
    let bev: Vec<u8> = (0..3 * h * w).map(|i| ((i * 104_729) % 241) as u8).collect();
    let (radar, bev) = det.inputs(&radar, &bev, 1, h, w)?;
    // Running statistics away from their initial (0, 1): two training-mode passes.
    for _ in 0..2 {
        det.backbone.forward_t(&radar, bev.as_ref(), true)?;
    }
    let fused = det.detect(&radar, bev.as_ref())?;
    let reference = fusion_net::batch_norm::with_reference_layers(|| det.detect(&radar, bev.as_ref()))?;
    let (fused, reference) = (&fused[0], &reference[0]);
    assert!(!fused.is_empty(), "the seeded paper detector finds nothing: the comparison would be empty");
    assert_eq!(fused.len(), reference.len(), "detection counts differ");
    for (k, (a, b)) in fused.iter().zip(reference).enumerate() {
        assert_eq!(a.class, b.class, "detection {k}: class");
        assert!((a.score - b.score).abs() < 1e-4, "detection {k}: score {} vs {}", a.score, b.score);
        let (p, q) = (a.obb, b.obb);
        let close = [(p.cx, q.cx), (p.cy, q.cy), (p.w, q.w), (p.h, q.h), (p.angle, q.angle)]
            .iter()
            .all(|(x, y)| (x - y).abs() <= 1e-3 * (1.0 + x.abs()));
        assert!(close, "detection {k}: box {p:?} vs {q:?}");
    }
    Ok(())
}
