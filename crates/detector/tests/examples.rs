//! The crate's example program on the vendored real RADIATE fixture, with a freshly initialised
//! tiny model saved as a checkpoint (so the test needs no training).

#[path = "../examples/detect_sequence.rs"]
mod detect_sequence;

use std::path::Path;

use candle_core::Device;
use detector::{DataProvenance, Detector, ModelConfig, TrainState};

#[test]
fn the_detect_sequence_example_runs_a_checkpoint_on_real_frames() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = ModelConfig { backbone: fusion_net::FusionNetConfig::tiny(), head: rpn_obb::HeadConfig::default() };
    let det = Detector::new(&cfg, 7, &Device::Cpu).unwrap();
    det.varmap.save(dir.path().join(detector::checkpoint::MODEL_FILE)).unwrap();
    let prep = prepare::PrepareConfig { downsample: 4, ..prepare::PrepareConfig::default() };
    let state = TrainState {
        iteration: 0,
        seed: 7,
        skipped_steps: 0,
        best_ap50: None,
        best_iteration: None,
        config_toml: toml::to_string(&cfg).unwrap(),
        data: DataProvenance {
            grid: prepare::Plan::new(&prep).unwrap().grid,
            classes: vec!["vehicle".into()],
            prepare_config: serde_json::to_value(&prep).unwrap(),
        },
        average_count: None,
        init_from: None,
    };
    let state_path = dir.path().join(detector::checkpoint::STATE_FILE);
    std::fs::write(state_path, serde_json::to_vec(&state).unwrap()).unwrap();

    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../radiate-io/tests/fixtures/tiny_foggy");
    let out = detect_sequence::run(dir.path(), &fixture, 0.5).unwrap();
    // The fixture's radar frames 1, 7 and 11 all have a synchronised Lidar scan.
    let frames: Vec<u32> = out.frames.iter().map(|f| f.radar_frame).collect();
    assert_eq!(frames, vec![1, 7, 11]);
    assert_eq!(out.coco_json().as_array().unwrap().len(), out.count());
    assert_eq!(out.radiate_json()["frames"].as_array().unwrap().len(), 3);
}
