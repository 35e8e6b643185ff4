"""PyTorch CPU reference for the `paper` detector of `radfuse` (inference and one training step).

The same network as `radfuse train --config paper` (TrainConfig::paper(), Table I of Munir et
al.): the mid-fusion backbone of torch_bench.py with the paper's widths and depths and no
residuals, on 1152x1152 radar and BEV inputs (3 channels each); the RPN head (3x3 conv
1024 -> 1024 + ReLU, 1x1 objectness for A = 60 anchors and 1x1 deltas 5A); the box head
(7x7 pooling, FC 50176 -> 1024 -> 1024, class 2 and box 5 outputs). PyTorch core has no rotated
RoI pooling: torchvision's axis-aligned `roi_align` (aligned, sampling_ratio 2, the paper
preset's setting) stands in for ROIAlignRotated. Not included, so PyTorch gets the benefit:
anchor labelling, proposal decoding and rotated NMS, RoI matching and sampling, data loading.
radfuse's measured numbers include all of them.

  --mode infer   one frame: backbone + RPN head + top-k (6000) + box head on 1000 RoIs, in
                 eval mode under torch.inference_mode(); median seconds per frame.
  --mode train   one SGD step (momentum 0.9, weight decay 1e-4) at --batch B: forward with
                 BatchNorm in training mode, BCE on 256 sampled anchors per image, smooth L1
                 (beta 1/9) on the positives, the box head on 128 RoIs per image with
                 cross-entropy and L1, backward, step; median seconds per iteration.

Prints one JSON line: {"mode", "batch", "threads", "torch", "seconds" (median), "all"
(every timed repeat), "peak_rss_gb" (ru_maxrss of this process), "params"}. One process per
measurement, so that peak RSS is that measurement's own; `cargo xtask bench paper
--torch-python PATH` runs it.

Run: python3 crates/fusion-net/bench-scripts/torch_paper.py --mode infer [--repeats 3] [--threads 2]
"""
import argparse
import json
import resource
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision

from torch_bench import Gate, Branch

# FusionNetConfig::paper() (crates/fusion-net/src/config.rs): input 1152, stride 16, stem 64,
# block I 256 x 3 (k 11), block II 512 x 4 (k 11), PFS 512 -> 1024 x 5 (k 11, d 2/4/8, shared,
# sum), output 1024, attention reduction 2, no residuals.
PAPER = dict(size=1152, stem=64, c1=256, d1=3, k1=11, c2=512, d2=4, k2=11,
             cp=512, cp_out=1024, dp=5, kp=11, dilations=(2, 4, 8), out=1024, reduction=2,
             residual=False)
A = 60             # 5 sizes x 3 ratios x 4 angles
STRIDE = 16
POOLED = 7
PRE_NMS_TEST = 6000
POST_NMS_TEST = 1000
ROIS_TRAIN = 128   # sampled RoIs per image
ANCHORS_TRAIN = 256


class PaperMid(nn.Module):
    def __init__(s, t):
        super().__init__()
        s.r = Branch(t); s.l = Branch(t)
        s.g1 = Gate(t["c1"], t["reduction"]); s.g2 = Gate(t["c2"], t["reduction"])
        s.fusion = nn.Conv2d(2 * t["cp_out"], t["out"], 1)

    def forward(s, radar, bev):
        r = s.r.bn(F.relu(s.r.stem(radar)))
        l = s.l.bn(F.relu(s.l.stem(bev)))
        for a, b in zip(s.r.b1, s.l.b1):
            r, l = a(r), b(l)
        r = s.g1(r, l)
        for a, b in zip(s.r.b2, s.l.b2):
            r, l = a(r), b(l)
        r = s.g2(r, l)
        for a, b in zip(s.r.pfs, s.l.pfs):
            r, l = a(r), b(l)
        return s.fusion(torch.cat([r, l], 1))


class Head(nn.Module):
    def __init__(s, c=1024, fc=1024):
        super().__init__()
        s.conv = nn.Conv2d(c, c, 3, padding=1)
        s.obj = nn.Conv2d(c, A, 1)
        s.deltas = nn.Conv2d(c, 5 * A, 1)
        s.fc1 = nn.Linear(c * POOLED * POOLED, fc)
        s.fc2 = nn.Linear(fc, fc)
        s.cls = nn.Linear(fc, 2)
        s.box = nn.Linear(fc, 5)

    def rpn(s, f):
        t = F.relu(s.conv(f))
        return s.obj(t), s.deltas(t)

    def box_head(s, f, rois):
        pooled = torchvision.ops.roi_align(f, rois, (POOLED, POOLED), 1.0 / STRIDE, 2, True)
        h = F.relu(s.fc2(F.relu(s.fc1(pooled.flatten(1)))))
        return s.cls(h), s.box(h)


def random_rois(batch, per_image, size, gen):
    """(batch * per_image, 5) boxes [b, x1, y1, x2, y2] of 10-200 px inside the image."""
    rows = []
    for b in range(batch):
        wh = torch.rand(per_image, 2, generator=gen) * 190 + 10
        xy = torch.rand(per_image, 2, generator=gen) * (size - wh)
        rows.append(torch.cat([torch.full((per_image, 1), float(b)), xy, xy + wh], 1))
    return torch.cat(rows)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mode", choices=["infer", "train"], required=True)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    net, head = PaperMid(PAPER), Head()
    params = sum(p.numel() for p in net.parameters()) + sum(p.numel() for p in head.parameters())
    size, b = PAPER["size"], args.batch
    radar = torch.rand(b, 3, size, size, generator=gen)
    bev = torch.rand(b, 3, size, size, generator=gen)

    if args.mode == "infer":
        net.eval(); head.eval()

        def step():
            with torch.inference_mode():
                f = net(radar, bev)
                obj, deltas = head.rpn(f)
                top = obj.flatten(1).topk(PRE_NMS_TEST, dim=1).indices
                deltas.flatten(2)  # decoding and rotated NMS are not part of PyTorch core
                rois = random_rois(b, POST_NMS_TEST, size, gen)
                cls, box = head.box_head(f, rois)
                cls.softmax(-1)
                return top, box
    else:
        net.train(); head.train()
        opt = torch.optim.SGD(list(net.parameters()) + list(head.parameters()), lr=1e-4, momentum=0.9,
                              weight_decay=1e-4)
        n_cells = (size // STRIDE) ** 2 * A
        anchor_idx = torch.stack([torch.randperm(n_cells, generator=gen)[:ANCHORS_TRAIN] for _ in range(b)])
        anchor_lbl = (torch.rand(b, ANCHORS_TRAIN, generator=gen) < 0.5).float()
        anchor_tgt = torch.randn(b, ANCHORS_TRAIN, 5, generator=gen) * 0.1
        rois = random_rois(b, ROIS_TRAIN, size, gen)
        roi_lbl = (torch.rand(b * ROIS_TRAIN, generator=gen) < 0.25).long()
        roi_tgt = torch.randn(b * ROIS_TRAIN, 5, generator=gen) * 0.1

        def step():
            opt.zero_grad(set_to_none=True)
            f = net(radar, bev)
            obj, deltas = head.rpn(f)
            obj = obj.permute(0, 2, 3, 1).reshape(b, -1)
            deltas = deltas.view(b, A, 5, *deltas.shape[-2:]).permute(0, 3, 4, 1, 2).reshape(b, -1, 5)
            logit = obj.gather(1, anchor_idx)
            d = deltas.gather(1, anchor_idx[..., None].expand(-1, -1, 5))
            rpn_cls = F.binary_cross_entropy_with_logits(logit, anchor_lbl)
            rpn_reg = (F.smooth_l1_loss(d, anchor_tgt, reduction="none", beta=1 / 9).sum(-1)
                       * anchor_lbl).sum() / (b * ANCHORS_TRAIN)
            cls, box = head.box_head(f, rois)
            roi_cls = F.cross_entropy(cls, roi_lbl)
            roi_reg = (F.l1_loss(box, roi_tgt, reduction="none").sum(-1) * roi_lbl).sum() / roi_lbl.numel()
            loss = rpn_cls + 10 * rpn_reg + roi_cls + roi_reg
            loss.backward()
            opt.step()
            return loss.item()

    for _ in range(args.warmup):
        step()
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9
    print(json.dumps({"mode": args.mode, "batch": b, "threads": torch.get_num_threads(),
                      "torch": torch.__version__, "seconds": statistics.median(times), "all": times,
                      "peak_rss_gb": peak_gb, "params": params}))


if __name__ == "__main__":
    main()
