//! The crate's example programs, run on tiny inputs: a few iterations on a few synthetic frames,
//! and the inference profile of the `tiny` preset on smaller images.

#[path = "../examples/profile_inference.rs"]
mod profile_inference;
#[path = "../examples/train_synthetic.rs"]
mod train_synthetic;

#[test]
fn the_profile_inference_example_times_every_stage() {
    let mut cfg = trainer::TrainConfig::tiny();
    (cfg.backbone.input.height, cfg.backbone.input.width) = (128, 160);
    let (stages, proposals) = profile_inference::run(&cfg, 1).unwrap();
    let names: Vec<&str> = stages.iter().map(|s| s.0).collect();
    assert_eq!(names, ["backbone", "rpn", "roi", "total"]);
    assert!(stages.iter().all(|s| s.1 > 0.0 && s.1.is_finite()), "{stages:?}");
    let total = stages[3].1;
    assert!((total - stages[..3].iter().map(|s| s.1).sum::<f64>()).abs() < 1e-9);
    // A random model on random images still proposes boxes (at most post_nms_topk_test).
    assert!(proposals > 0 && proposals <= cfg.head.rpn.post_nms_topk_test, "{proposals}");
}

#[test]
fn the_train_synthetic_example_trains_and_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let plan = train_synthetic::Plan { sequences: 3, frames: 3, downsample: 4, iterations: 3 };
    let summary = train_synthetic::run(dir.path(), &plan).unwrap();
    assert_eq!((summary.iterations, summary.skipped_steps), (3, 0));
    // The final evaluation ran on the test sequence's frames and left a loadable checkpoint.
    assert!(summary.final_ap50.is_some_and(|a| (0.0..=1.0).contains(&a)), "{summary:?}");
    let ckpt = detector::Checkpoint::open(&dir.path().join("run")).unwrap();
    assert_eq!(ckpt.state.iteration, 3);
    ckpt.load_detector(&candle_core::Device::Cpu).unwrap();
}
