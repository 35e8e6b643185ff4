//! Analytic parameter and FLOP counts of a [`FusionNetConfig`], block by block, for
//! `radfuse model` (checked against the VarMap of a built network in the tests).
//!
//! Parameters are the trainable ones (BatchNorm running statistics are buffers, not counted).
//! FLOPs are `2 x multiply-accumulates` of the convolutions and matmuls for one image (batch 1)
//! at the configured input size, "same" padding counted in full; BatchNorm, activations, the
//! attention's sigmoid/product and residual additions are not counted.

use serde::Serialize;

use crate::config::{Fusion, FusionNetConfig, PfsMerge};
use crate::net::AttentionGate;

/// One row of the model table. `name` is the VarBuilder prefix of the block's weights.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct BlockSummary {
    /// Block name, e.g. `radar.block1.0`, `attention2`, `fusion`.
    pub name: String,
    /// Trainable parameters.
    pub params: usize,
    /// Output shape for one image, `[1, C, H, W]`.
    pub output_shape: [usize; 4],
    /// Floating-point operations for one image.
    pub flops: u64,
}

/// The block table of a configuration, in forward order (radar branch, Lidar branch,
/// interleaved by stage with the attention gates for mid fusion, then `fusion`).
pub fn block_summaries(cfg: &FusionNetConfig) -> Vec<BlockSummary> {
    let (fh, fw) = cfg.feature_size();
    let hw = (fh * fw) as u64;
    let mut rows = Vec::new();
    let branches: Vec<(&str, usize)> = match cfg.fusion {
        Fusion::RadarOnly => vec![("radar", cfg.input.radar_channels)],
        Fusion::LidarOnly => vec![("lidar", cfg.input.bev_channels)],
        Fusion::Early => vec![("early", cfg.input.radar_channels + cfg.input.bev_channels)],
        Fusion::Late | Fusion::Mid => vec![("radar", cfg.input.radar_channels), ("lidar", cfg.input.bev_channels)],
    };
    let stages: Vec<Vec<Vec<BlockSummary>>> =
        branches.iter().map(|(name, cin)| branch_rows(cfg, name, *cin, fh, fw)).collect();
    let gate = |name: &str, c: usize| {
        let inter = AttentionGate::inter_channels(c, cfg.attention.reduction);
        BlockSummary {
            name: name.to_owned(),
            params: 2 * c * inter + inter + inter + 1,
            output_shape: [1, c, fh, fw],
            flops: 2 * hw * (2 * c * inter + inter) as u64,
        }
    };
    for stage in 0..3 {
        for branch in &stages {
            rows.extend(branch[stage].iter().cloned());
        }
        if cfg.fusion == Fusion::Mid && stage == 0 {
            rows.push(gate("attention1", cfg.block1.channels));
        }
        if cfg.fusion == Fusion::Mid && stage == 1 {
            rows.push(gate("attention2", cfg.block2.channels));
        }
    }
    let cin = branches.len() * cfg.pfs.out_channels;
    rows.push(BlockSummary {
        name: "fusion".to_owned(),
        params: cin * cfg.out_channels + cfg.out_channels,
        output_shape: [1, cfg.out_channels, fh, fw],
        flops: 2 * hw * (cin * cfg.out_channels) as u64,
    });
    rows
}

/// Sum of the parameters of [`block_summaries`]: the backbone (branches, attention, fusion conv).
pub fn backbone_params(cfg: &FusionNetConfig) -> usize {
    block_summaries(cfg).iter().map(|row| row.params).sum()
}

/// Rows of one branch grouped by stage: [input + block I, block II, PFS].
fn branch_rows(cfg: &FusionNetConfig, branch: &str, cin: usize, fh: usize, fw: usize) -> Vec<Vec<BlockSummary>> {
    let hw = (fh * fw) as u64;
    let pw =
        |cin: usize, cout: usize, bias: bool| (cin * cout + if bias { cout } else { 0 }, 2 * hw * (cin * cout) as u64);
    let dw = |c: usize, k: usize, bias: bool| (c * k * k + if bias { c } else { 0 }, 2 * hw * (c * k * k) as u64);
    let bn = |c: usize| 2 * c;
    let row = |name: String, params: usize, c: usize, flops: u64| BlockSummary {
        name,
        params,
        output_shape: [1, c, fh, fw],
        flops,
    };

    let ib = &cfg.input_block;
    let patch = cin * ib.kernel * ib.kernel;
    let mut stage1 = vec![row(
        format!("{branch}.input"),
        patch * ib.channels + ib.channels + bn(ib.channels),
        ib.channels,
        2 * hw * (patch * ib.channels) as u64,
    )];
    let mut c = ib.channels;
    let b1 = &cfg.block1;
    for i in 0..b1.depth {
        let (p1, f1) = pw(c, b1.channels, false);
        let (p2, f2) = dw(b1.channels, b1.kernel, true);
        stage1.push(row(format!("{branch}.block1.{i}"), p1 + bn(b1.channels) + p2, b1.channels, f1 + f2));
        c = b1.channels;
    }
    let mut stage2 = Vec::new();
    let b2 = &cfg.block2;
    for i in 0..b2.depth {
        let (p1, f1) = pw(c, b2.channels, false);
        let (p2, f2) = dw(b2.channels, b2.kernel, true);
        let (p3, f3) = pw(b2.channels, b2.channels, true);
        stage2.push(row(format!("{branch}.block2.{i}"), p1 + bn(b2.channels) + p2 + p3, b2.channels, f1 + f2 + f3));
        c = b2.channels;
    }
    let mut stage3 = Vec::new();
    let p = &cfg.pfs;
    let n_dil = p.dilations.len();
    for i in 0..p.depth {
        let (p1, f1) = pw(c, p.channels, false);
        let (pd, fd) = dw(p.channels, p.kernel, false);
        let dw_params = if p.shared_weights { pd } else { pd * n_dil };
        let (pm, fm) = match p.merge {
            PfsMerge::Concat => pw(p.channels * n_dil, p.channels, false),
            PfsMerge::Sum | PfsMerge::Mean => (0, 0),
        };
        let (p2, f2) = pw(p.channels, p.out_channels, true);
        stage3.push(row(
            format!("{branch}.pfs.{i}"),
            p1 + bn(p.channels) + dw_params + pm + bn(p.channels) + p2,
            p.out_channels,
            f1 + fd * n_dil as u64 + fm + f2,
        ));
        c = p.out_channels;
    }
    vec![stage1, stage2, stage3]
}
