"""PyTorch CPU reference timings for the fusion-net criterion benches (benches/depthwise.rs).

Measures, with torch.set_num_threads(2) and f32, the same work as the Rust bench ids:
  depthwise_fwd_bwd/torch/k11_d1, k11_d4   depthwise 11x11 conv on (1, 256, 72, 72), fwd + bwd
  conv1x1_fwd_bwd/torch/256_512            1x1 conv 256 -> 512 on (1, 256, 72, 72), fwd + bwd
  backbone_fwd_bwd/torch/tiny_mid_b2       the `tiny` preset (mid fusion), batch 2, fwd + bwd

Run: python3 crates/fusion-net/bench-scripts/torch_bench.py [--repeats 10]
The tiny backbone mirrors FusionNetConfig::tiny() (crates/fusion-net/src/config.rs); keep the
TINY dict below in sync with it.
"""
import argparse
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

# FusionNetConfig::tiny(): input 576x576, stride 16, widths and depths below, residual on,
# PFS dilations (2, 4, 8) with shared weights merged by sum, attention reduction 2.
TINY = dict(size=576, stem=32, c1=64, d1=1, k1=7, c2=96, d2=1, k2=7,
            cp=96, cp_out=128, dp=1, kp=5, dilations=(2, 4, 8), out=128, reduction=2)


def timeit(fn, repeats, warmup=2):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, min(times) * 1e3, max(times) * 1e3


def dw_same(x, weight, dilation):
    k = weight.shape[-1]
    total = dilation * (k - 1)
    lo = total // 2
    x = F.pad(x, (lo, total - lo, lo, total - lo))
    return F.conv2d(x, weight, None, 1, 0, dilation, groups=x.shape[1])


class Block1(nn.Module):
    def __init__(s, cin, c, k, residual=True):
        super().__init__()
        s.pw = nn.Conv2d(cin, c, 1, bias=False); s.bn = nn.BatchNorm2d(c)
        s.dw = nn.Parameter(torch.randn(c, 1, k, k) * 0.1); s.b = nn.Parameter(torch.zeros(c))
        s.residual = residual

    def forward(s, x):
        h = s.bn(s.pw(x))
        d = dw_same(h, s.dw, 1) + s.b[None, :, None, None]
        return F.relu(d + h if s.residual else d)


class Block2(nn.Module):
    def __init__(s, cin, c, k, residual=True):
        super().__init__()
        s.pw1 = nn.Conv2d(cin, c, 1, bias=False); s.bn = nn.BatchNorm2d(c)
        s.dw = nn.Parameter(torch.randn(c, 1, k, k) * 0.1); s.b = nn.Parameter(torch.zeros(c))
        s.pw2 = nn.Conv2d(c, c, 1)
        s.residual = residual

    def forward(s, x):
        h = s.bn(s.pw1(x))
        d = dw_same(h, s.dw, 1) + s.b[None, :, None, None]
        return F.relu(s.pw2(d + h if s.residual else d))


class Pfs(nn.Module):
    def __init__(s, cin, c, cout, k, dilations, residual=True):
        super().__init__()
        s.pw1 = nn.Conv2d(cin, c, 1, bias=False); s.bn1 = nn.BatchNorm2d(c)
        s.dw = nn.Parameter(torch.randn(c, 1, k, k) * 0.1); s.dil = dilations
        s.bn2 = nn.BatchNorm2d(c); s.pw2 = nn.Conv2d(c, cout, 1)
        s.residual = residual

    def forward(s, x):
        h = s.bn1(s.pw1(x))
        m = sum(dw_same(h, s.dw, d) for d in s.dil)
        return F.relu(s.pw2(s.bn2(m + h if s.residual else m)))


class Branch(nn.Module):
    def __init__(s, t):
        super().__init__()
        res = t.get("residual", True)
        s.stem = nn.Conv2d(3, t["stem"], 16, 16); s.bn = nn.BatchNorm2d(t["stem"])
        s.b1 = nn.ModuleList([Block1(t["stem"] if i == 0 else t["c1"], t["c1"], t["k1"], res) for i in range(t["d1"])])
        s.b2 = nn.ModuleList([Block2(t["c1"] if i == 0 else t["c2"], t["c2"], t["k2"], res) for i in range(t["d2"])])
        s.pfs = nn.ModuleList([Pfs(t["c2"] if i == 0 else t["cp_out"], t["cp"], t["cp_out"], t["kp"], t["dilations"], res)
                               for i in range(t["dp"])])


class Gate(nn.Module):
    def __init__(s, c, r):
        super().__init__()
        s.wr = nn.Conv2d(c, c // r, 1, bias=False); s.wl = nn.Conv2d(c, c // r, 1); s.psi = nn.Conv2d(c // r, 1, 1)

    def forward(s, xr, xl):
        return xr + xr * torch.sigmoid(s.psi(F.relu(s.wr(xr) + s.wl(xl))))


class TinyMid(nn.Module):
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


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")

    x = torch.randn(1, 256, 72, 72, requires_grad=True)
    for dil in (1, 4):
        w = torch.randn(256, 1, 11, 11, requires_grad=True)

        def step():
            dw_same(x, w, dil).sum().backward()
        print("depthwise_fwd_bwd/torch/k11_d%d: median %.1f ms (min %.1f, max %.1f)" % ((dil,) + timeit(step, args.repeats)))

        def fwd():
            with torch.no_grad():
                dw_same(x, w, dil)
        print("depthwise_fwd/torch/k11_d%d: median %.1f ms (min %.1f, max %.1f)" % ((dil,) + timeit(fwd, args.repeats)))

    w1 = torch.randn(512, 256, 1, 1, requires_grad=True)

    def step1x1():
        F.conv2d(x, w1).sum().backward()
    print("conv1x1_fwd_bwd/torch/256_512: median %.1f ms (min %.1f, max %.1f)" % timeit(step1x1, args.repeats))

    net = TinyMid(TINY).train()
    radar = torch.rand(2, 3, TINY["size"], TINY["size"])
    bev = torch.rand(2, 3, TINY["size"], TINY["size"])

    def step_net():
        net(radar, bev).pow(2).mean().backward()
    n_params = sum(p.numel() for p in net.parameters())
    print("backbone_fwd_bwd/torch/tiny_mid_b2 (%d params): median %.1f ms (min %.1f, max %.1f)"
          % ((n_params,) + timeit(step_net, args.repeats)))


if __name__ == "__main__":
    main()
