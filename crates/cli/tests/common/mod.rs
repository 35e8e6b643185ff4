//! Shared pieces of the `radfuse` integration tests: the micro network config.

/// A tiny network and head (everything but the `[run]` section), so a debug-build iteration
/// takes well under a second.
pub const MICRO_NET: &str = r#"
preset = "tiny"
[backbone]
out_channels = 16
[backbone.input_block]
channels = 8
[backbone.block1]
channels = 16
kernel = 3
[backbone.block2]
channels = 16
kernel = 3
[backbone.pfs]
channels = 16
out_channels = 16
kernel = 3
[head.rpn]
pre_nms_topk_train = 200
post_nms_topk_train = 50
pre_nms_topk_test = 100
post_nms_topk_test = 30
[head.roi]
fc_dim = 32
batch_size_per_image = 32
[data]
batch_size = 2
crop = [128, 128]
workers = 2
"#;

/// [`MICRO_NET`] with the `[run]` section `run` (its lines, without the header).
pub fn micro(run: &str) -> String {
    format!("{MICRO_NET}[run]\n{run}")
}
