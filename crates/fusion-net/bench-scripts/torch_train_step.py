"""PyTorch CPU reference for one `tiny` training step of `radfuse train` (the whole network).

Mirrors the demo configuration (xtask/demo.toml): the tiny mid-fusion backbone
(torch_bench.TinyMid, FusionNetConfig::tiny()) on a batch of two 384x384 crops (radar and BEV,
3 channels each), the RPN head (3x3 conv 128 -> 128 + ReLU, 1x1 objectness for A = 48 anchors
and 1x1 deltas 5A) with BCE on 256 sampled anchors per image and L1 on the positives, the RoI
stage on 128 RoIs per image (a thin map, 1x1 conv 128 -> 32 + ReLU, pooled by a rotated 7x7
bilinear pooling written with affine_grid + grid_sample, one sample per bin, standing in for
ROIAlignRotated; `--thin 0` pools the 128 channels as `tiny` did before session 35), FC 1568 ->
256 -> 256, class (2) and box (5) outputs with cross-entropy and L1, then backward and an AdamW
step.
Not included (so PyTorch gets the benefit): anchor matching, proposal decoding and NMS, data
loading. radfuse's measured step includes all of them.

Run: python3 crates/fusion-net/bench-scripts/torch_train_step.py [--repeats 20] [--threads 2] [--thin 32]
"""
import argparse
import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from torch_bench import TINY, TinyMid, timeit

A = 48          # 4 sizes x 3 ratios x 4 angles (tiny)
ROIS = 128      # sampled RoIs per image (the paper)
POOLED = 7
STRIDE = 16


class Head(nn.Module):
    def __init__(s, c=128, fc=256, thin=32):
        super().__init__()
        s.conv = nn.Conv2d(c, c, 3, padding=1)
        s.obj = nn.Conv2d(c, A, 1)
        s.deltas = nn.Conv2d(c, 5 * A, 1)
        # head.roi.thin_channels (tiny: 32): the map the RoIs are pooled from.
        s.thin = nn.Conv2d(c, thin, 1) if thin else None
        s.fc1 = nn.Linear((thin or c) * POOLED * POOLED, fc)
        s.fc2 = nn.Linear(fc, fc)
        s.cls = nn.Linear(fc, 2)
        s.box = nn.Linear(fc, 5)


def rotated_pool(features, rois):
    """(B, C, H, W), rois (R, 6) [b, cx, cy, w, h, angle_deg] in pixels -> (R, C, 7, 7)."""
    b, c, h, w = features.shape
    idx = rois[:, 0].long()
    cx, cy, rw, rh, ang = (rois[:, k] for k in range(1, 6))
    t = ang * math.pi / 180
    cos, sin = torch.cos(t), torch.sin(t)
    # Normalised [-1, 1] coordinates of the feature map (align_corners=False convention).
    sx, sy = rw / (w * STRIDE), rh / (h * STRIDE)
    theta = torch.stack([
        torch.stack([cos * sx, -sin * sy, (2 * cx / (w * STRIDE)) - 1], 1),
        torch.stack([sin * sx, cos * sy, (2 * cy / (h * STRIDE)) - 1], 1),
    ], 1)
    grid = F.affine_grid(theta, (rois.shape[0], c, POOLED, POOLED), align_corners=False)
    return F.grid_sample(features[idx], grid, align_corners=False)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--thin", type=int, default=32, help="thin RoI map channels (tiny: 32; 0 = off)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    t = dict(TINY, size=384)
    net, head = TinyMid(t).train(), Head(thin=args.thin)
    params = list(net.parameters()) + list(head.parameters())
    opt = torch.optim.AdamW(params, lr=1e-3, weight_decay=1e-4)
    b, size = 2, t["size"]
    fh = size // STRIDE
    radar, bev = torch.rand(b, 3, size, size), torch.rand(b, 3, size, size)
    # Fixed "sampled" anchors and RoIs with targets (the host-side sampling is not timed).
    anchor_idx = torch.randint(0, fh * fh * A, (b, 256))
    anchor_lbl = (torch.rand(b, 256) < 0.1).float()
    anchor_tgt = torch.randn(b, 256, 5) * 0.1
    rois = torch.cat([torch.randint(0, b, (b * ROIS, 1)).float(),
                      torch.rand(b * ROIS, 2) * size, 14 + torch.rand(b * ROIS, 1) * 20,
                      28 + torch.rand(b * ROIS, 1) * 10, torch.rand(b * ROIS, 1) * 180 - 90], 1)
    roi_cls = (torch.rand(b * ROIS) < 0.5).long()
    roi_tgt = torch.randn(b * ROIS, 5) * 0.1

    def step():
        opt.zero_grad(set_to_none=True)
        f = net(radar, bev)
        x = F.relu(head.conv(f))
        obj = head.obj(x).permute(0, 2, 3, 1).reshape(b, -1)
        dl = head.deltas(x).permute(0, 2, 3, 1).reshape(b, -1, 5)
        o = torch.gather(obj, 1, anchor_idx)
        d = torch.gather(dl, 1, anchor_idx[..., None].expand(-1, -1, 5))
        rpn = F.binary_cross_entropy_with_logits(o, anchor_lbl) + \
            10 * ((d - anchor_tgt).abs().sum(-1) * anchor_lbl).sum() / (b * fh * fh)
        m = F.relu(head.thin(f)) if head.thin is not None else f
        p = rotated_pool(m, rois).flatten(1)
        h = F.relu(head.fc2(F.relu(head.fc1(p))))
        cls, box = head.cls(h), head.box(h)
        fg = roi_cls.float()
        roi = F.cross_entropy(cls, roi_cls) + ((box - roi_tgt).abs().sum(-1) * fg).sum() / (b * ROIS)
        (rpn + roi).backward()
        opt.step()

    n = sum(p.numel() for p in params)
    med, lo, hi = timeit(step, args.repeats, warmup=3)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, {n} parameters")
    print(f"train_step/torch/tiny_mid_b2_384: median {med:.1f} ms (min {lo:.1f}, max {hi:.1f}) = {1000 / med:.2f} it/s")


if __name__ == "__main__":
    main()
