//! The presets as the command line prints them: `radfuse model --json` and `radfuse train
//! --print-config` report the paper's numbers (Munir et al., Table I and §IV-B).

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_radfuse");

fn json_of(args: &[&str]) -> serde_json::Value {
    let out = Command::new(BIN).args(args).output().expect("radfuse runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

#[test]
fn model_json_reports_the_literal_table_i_network() {
    let v = json_of(&["model", "--config", "paper", "--json"]);
    let r = &v["resolved"];
    assert_eq!(r["residual"], false);
    assert_eq!(r["fusion"], "mid");
    assert_eq!(r["input_block"]["kernel"], 16);
    assert_eq!(r["block1"]["kernel"], 11);
    assert_eq!(r["pfs"]["dilations"], serde_json::json!([2, 4, 8]));
    // 18.1M backbone parameters (docs/FUSION_NET.md).
    let params = v["backbone_params"].as_u64().unwrap();
    assert!((18_000_000..18_200_000).contains(&params), "{params}");
}

#[test]
fn train_print_config_resolves_the_paper_preset_without_training() {
    let v = json_of(&["train", "--config", "paper", "--print-config"]);
    assert_eq!(v["run"]["iterations"], 100_000);
    assert_eq!(v["data"]["batch_size"], 4);
    assert_eq!(v["solver"]["optimizer"], "sgd");
    assert_eq!(v["solver"]["base_lr"], 0.02);
    assert!(v["head"]["rpn"]["smooth_l1_beta"].as_f64().unwrap() > 0.0);
    assert_eq!(v["backbone"]["residual"], false);
    // Flags apply before printing.
    let v = json_of(&["train", "--config", "tiny", "--print-config", "--iterations", "7", "--fusion", "late"]);
    assert_eq!((v["run"]["iterations"].as_u64(), v["backbone"]["fusion"].as_str()), (Some(7), Some("late")));
}

#[test]
fn train_gpus_without_the_cuda_feature_is_a_usage_error_naming_the_flag() {
    // The CI build has no `cuda` feature, so no NCCL: `--gpus` must say so before touching the
    // data or the run folder (exit code 2: the user's request cannot be served by this build).
    if cfg!(feature = "cuda") {
        return;
    }
    let out = Command::new(BIN)
        .args(["train", "--gpus", "2", "--data", "/nonexistent", "--out", "/nonexistent/run"])
        .output()
        .expect("radfuse runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--gpus") && stderr.contains("cuda"), "{stderr}");
}
