#!/usr/bin/env python3
"""radfuse GPU check: the half that runs on the GPU machine (docs/GPU.md).

`cargo xtask gpu-check` builds radfuse with `--features cuda` and packs target/gpu-check/:
bundle.tar.xz (stripped `radfuse`, the custom-op test binaries, the depthwise and rpn-obb bench
binaries, a synthetic prepared set at 1152x1152) and this script. On the GPU machine (Python 3,
optionally PyTorch, no Rust, no network):

    python3 gpu_check.py --out DIR

runs, printing one summary line per check and writing DIR/gpu.json:
  libraries      the binaries' CUDA libraries resolve (driver, cuBLAS, cuRAND, cudart 13)
  ops/depthwise  depthwise_device: CUDA vs the CPU op, values and gradients, random shapes and the
                 paper's (4, 512, 72, 72) 11x11 at d = 1, 2, 4, 8 (max abs diff <= 1e-4), and
                 deterministic gradients
  ops/roi_align  roi_align_device: the same for ROIAlignRotated, incl. (4, 1024, 72, 72) x 512 RoIs
  time/depthwise criterion: custom fwd+bwd at d = 1, 2, 4, 8 vs candle's grouped conv2d on CUDA,
                 and PyTorch conv2d(groups=C) when torch has CUDA (floors: >= 5x candle, < torch)
  time/roi_align criterion: ROIAlignRotated custom vs the composed reference on CUDA
  train          `radfuse train --config paper` at batch 4 on cuda:0: step time (median after the
                 first two), peak GPU memory (floor: <= 150 ms per step)
  eval           `radfuse eval` of that run on the test split: frames/s
  train/gpus1    `radfuse train --gpus 1` (tiny, 3 iterations): the data-parallel launcher, the NCCL
                 rendezvous and every collective of a step on one rank; checkpoint and log written
It finishes in about 3-4 minutes on one H100 (hard budget --budget, default 330 s).

`--dry-run-cpu` (what `cargo xtask gpu-dry-run` runs on a machine without a GPU, with the no-GPU
driver stub on --lib-path) checks the logic: the CPU test cases, `tiny` training and evaluation on
the CPU, no benches.
"""

import argparse
import glob
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
NEEDED = ["libcuda.so.1", "libcublas.so.13", "libcublasLt.so.13", "libcurand.so.10", "libcudart.so.13", "libnccl.so.2"]
TOL = 1e-4


class Check:
    def __init__(self, report, name):
        self.report, self.name, self.start = report, name, time.time()

    def done(self, ok, summary, **data):
        status = "PASS" if ok else "FAIL"
        secs = time.time() - self.start
        print(f"gpu-check: {status} {self.name:<15} {summary} ({secs:.0f} s)", flush=True)
        self.report["checks"][self.name] = dict(status=status, summary=summary, seconds=round(secs, 1), **data)
        self.report.save()
        return ok


class Report(dict):
    def __init__(self, path):
        super().__init__(checks={})
        self.path = path

    def save(self):
        with open(self.path, "w") as f:
            json.dump(self, f, indent=2, default=str)


def run(cmd, env, timeout, **kw):
    """Runs cmd, returning (returncode, combined output); 124 on timeout."""
    try:
        p = subprocess.run(cmd, env=env, timeout=max(timeout, 1), stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, **kw)
        return p.returncode, p.stdout
    except subprocess.TimeoutExpired as e:
        out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        return 124, out + f"\n[timed out after {timeout:.0f} s]"


def tail(text, n=25):
    return "\n".join(text.strip().splitlines()[-n:])


def find_cuda_libs():
    """Folders holding the CUDA 13 runtime libraries: PyTorch's wheels, a toolkit, ldconfig."""
    dirs = []
    try:
        import importlib.util
        for mod in ("torch", "nvidia"):
            spec = importlib.util.find_spec(mod)
            if spec and spec.submodule_search_locations:
                for base in spec.submodule_search_locations:
                    site = os.path.dirname(base)
                    dirs += glob.glob(os.path.join(site, "nvidia", "*", "lib"))
                    dirs += glob.glob(os.path.join(site, "nvidia", "cu13", "lib"))
                    dirs += glob.glob(os.path.join(site, "torch", "lib"))
    except Exception:
        pass
    dirs += glob.glob("/usr/local/cuda*/lib64") + glob.glob("/usr/local/cuda*/targets/*/lib")
    dirs += ["/usr/lib/x86_64-linux-gnu", "/usr/lib64"]
    keep = []
    for d in dirs:
        if os.path.isdir(d) and d not in keep and any(os.path.exists(os.path.join(d, n)) for n in NEEDED[1:]):
            keep.append(d)
    return keep


def card_info(dry):
    info = {}
    if shutil.which("nvidia-smi"):
        code, out = run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total,compute_cap",
                         "--format=csv,noheader"], None, 20)
        if code == 0 and out.strip():
            parts = [p.strip() for p in out.strip().splitlines()[0].split(",")]
            info = dict(zip(["name", "driver", "memory_total", "compute_cap"], parts))
    try:
        import torch
        info["torch"] = torch.__version__
        info["torch_cuda"] = torch.version.cuda
        if torch.cuda.is_available() and "name" not in info:
            info["name"] = torch.cuda.get_device_name(0)
    except Exception as e:
        info["torch"] = f"unavailable ({type(e).__name__})"
    if dry:
        info.setdefault("name", "none (--dry-run-cpu)")
    return info


class MemoryPoller:
    """Peak GPU memory of one process (nvidia-smi --query-compute-apps), else of the whole GPU
    above its level at the start."""

    def __init__(self, pid):
        self.pid, self.peak, self.stop = pid, None, threading.Event()
        self.baseline = self._total()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _query(self, args):
        try:
            out = subprocess.run(["nvidia-smi"] + args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                 text=True, timeout=5).stdout
            return out.strip().splitlines()
        except Exception:
            return []

    def _total(self):
        lines = self._query(["--query-gpu=memory.used", "--format=csv,noheader,nounits", "-i", "0"])
        return float(lines[0]) if lines and lines[0].strip().replace(".", "").isdigit() else None

    def _loop(self):
        while not self.stop.is_set():
            used = None
            for line in self._query(["--query-compute-apps=pid,used_memory", "--format=csv,noheader,nounits"]):
                parts = [p.strip() for p in line.split(",")]
                if len(parts) == 2 and parts[0] == str(self.pid) and parts[1].isdigit():
                    used = float(parts[1])
            if used is None:
                total = self._total()
                if total is not None and self.baseline is not None:
                    used = total - self.baseline
            if used is not None:
                self.peak = used if self.peak is None else max(self.peak, used)
            self.stop.wait(0.2)

    def finish(self):
        self.stop.set()
        self.thread.join(timeout=6)
        return self.peak


def opcheck(report, name, binary, env, dry, timeout):
    chk = Check(report, name)
    args = [binary, "--nocapture", "--test-threads=1"] + (["cpu"] if dry else [])
    code, out = run(args, env, timeout)
    # With --nocapture the first case's line follows libtest's "test name ... " on the same line.
    cases = [json.loads(line[line.index("OPCHECK ") + 8:]) for line in out.splitlines() if "OPCHECK " in line]
    cuda = [c for c in cases if c["device"] == "cuda"]
    passed = re.search(r"test result: ok\. (\d+) passed", out)
    ok = code == 0 and passed is not None and (dry or len(cuda) > 0)
    worst = {}
    for c in cuda:
        for k, v in c.items():
            if k.endswith("_abs_vs_cpu"):
                worst[k] = max(worst.get(k, 0.0), v)
    paper = [c for c in cuda if c["case"].startswith("(4,512,72,72)") or c["case"].startswith("(4,1024,72,72)")]
    paper_worst = {}
    for c in paper:
        for k, v in c.items():
            if k.endswith("_abs_vs_cpu"):
                paper_worst[k] = max(paper_worst.get(k, 0.0), v)
    det = all(c.get("deterministic", True) for c in cuda)
    if dry:
        summary = f"{len(cases)} CPU cases (dry run: no CUDA cases)"
    else:
        diffs = " ".join(f"{k.replace('_abs_vs_cpu', '')} {v:.1e}" for k, v in sorted(paper_worst.items()))
        summary = (f"{len(cuda)} CUDA cases vs CPU, max|diff| on the paper's shapes: {diffs or 'none'} "
                   f"(tol {TOL:g}); gradients {'deterministic' if det else 'NOT deterministic'}")
    if not ok:
        summary += f"; exit {code}:\n{tail(out)}"
    return chk.done(ok, summary, cases=cases, max_abs_vs_cpu=worst, paper_max_abs_vs_cpu=paper_worst,
                    deterministic=det)


def criterion(binary, filt, env, home, timeout):
    """Runs a criterion bench binary on `filt`; returns ({full_id: mean ms}, output)."""
    env = dict(env, CRITERION_HOME=home)
    code, out = run([binary, "--bench", filt, "--warm-up-time", "1", "--measurement-time", "2", "--noplot"],
                    env, timeout)
    means = {}
    for bench in glob.glob(os.path.join(home, "**", "new", "benchmark.json"), recursive=True):
        with open(bench) as f:
            full_id = json.load(f)["full_id"]
        with open(os.path.join(os.path.dirname(bench), "estimates.json")) as f:
            means[full_id] = json.load(f)["mean"]["point_estimate"] / 1e6
    return code, means, out


TORCH_BENCH = r"""
import json, sys, torch
import torch.nn.functional as F
assert torch.cuda.is_available()
x = torch.randn(4, 512, 72, 72, device="cuda", requires_grad=True)
w = torch.randn(512, 1, 11, 11, device="cuda", requires_grad=True)
res = {"device": torch.cuda.get_device_name(0), "torch": torch.__version__,
       "cudnn": torch.backends.cudnn.version()}
for d in (1, 2, 4, 8):
    def step():
        x.grad = None; w.grad = None
        F.conv2d(x, w, padding=5 * d, dilation=d, groups=512).sum().backward()
    for _ in range(3):
        step()
    torch.cuda.synchronize()
    a, b = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    a.record()
    for _ in range(20):
        step()
    b.record()
    torch.cuda.synchronize()
    res[f"d{d}"] = a.elapsed_time(b) / 20
print(json.dumps(res))
"""


def time_depthwise(report, bins, env, work, timeout):
    chk = Check(report, "time/depthwise")
    code, means, out = criterion(bins["bench_depthwise"], "depthwise_cuda", env, os.path.join(work, "crit-dw"),
                                 timeout - 45)
    custom = {d: means.get(f"depthwise_cuda_fwd_bwd/custom/b4_c512_72x72_k11_d{d}") for d in (1, 2, 4, 8)}
    candle = {d: means.get(f"depthwise_cuda_fwd_bwd/candle/b4_c512_72x72_k11_d{d}") for d in (1, 8)}
    torch_ms, torch_note = {}, None
    tcode, tout = run([sys.executable, "-c", TORCH_BENCH], env, 40)
    if tcode == 0:
        t = json.loads(tout.strip().splitlines()[-1])
        torch_ms = {d: t[f"d{d}"] for d in (1, 2, 4, 8)}
        torch_note = {k: t[k] for k in ("torch", "cudnn", "device")}
    else:
        torch_note = f"PyTorch CUDA unavailable or failed: {tail(tout, 3)}"
    ok = code == 0 and all(v is not None for v in custom.values()) and all(v is not None for v in candle.values())
    speedup = {d: candle[d] / custom[d] for d in candle if ok}
    vs_torch = {d: torch_ms[d] / custom[d] for d in torch_ms if ok and custom.get(d)}
    floor_candle = ok and all(s >= 5.0 for s in speedup.values())
    floor_torch = ok and bool(vs_torch) and all(s > 1.0 for s in vs_torch.values())
    if ok:
        parts = [f"custom d{d} {custom[d]:.2f} ms" for d in (1, 2, 4, 8)]
        parts += [f"candle d{d} {candle[d]:.1f} ms ({speedup[d]:.0f}x)" for d in candle]
        parts += [f"torch d{d} {torch_ms[d]:.2f} ms ({vs_torch[d]:.2f}x)" for d in torch_ms]
        summary = "fwd+bwd (4,512,72,72) 11x11: " + ", ".join(parts)
        summary += f"; floors: >=5x candle {'met' if floor_candle else 'NOT met'}, faster than torch " + (
            ("met" if floor_torch else "NOT met") if vs_torch else "n/a (no torch)")
    else:
        summary = f"bench failed (exit {code}):\n{tail(out)}"
    return chk.done(ok, summary, custom_ms=custom, candle_ms=candle, torch_ms=torch_ms, torch=torch_note,
                    speedup_vs_candle=speedup, speedup_vs_torch=vs_torch,
                    floor_5x_candle=floor_candle, floor_faster_than_torch=floor_torch)


def time_roi(report, bins, env, work, timeout):
    chk = Check(report, "time/roi_align")
    code, means, out = criterion(bins["bench_rpn_obb"], "roi_align_rotated_cuda", env, os.path.join(work, "crit-roi"),
                                 timeout)
    keys = {"fwd custom": "roi_align_rotated_cuda/fwd/custom/b4_c1024_72x72_r512",
            "fwd+bwd custom": "roi_align_rotated_cuda/fwd_bwd/custom/b4_c1024_72x72_r512",
            "fwd+bwd composed": "roi_align_rotated_cuda/fwd_bwd/composed/b4_c1024_72x72_r512"}
    ms = {k: means.get(v) for k, v in keys.items()}
    ok = code == 0 and all(v is not None for v in ms.values())
    summary = ("(4,1024,72,72) x 512 RoIs: " + ", ".join(f"{k} {v:.2f} ms" for k, v in ms.items())) if ok else \
        f"bench failed (exit {code}):\n{tail(out)}"
    return chk.done(ok, summary, ms=ms)


def train_and_eval(report, bins, env, work, data, dry, iterations, timeout_train, timeout_eval):
    chk = Check(report, "train")
    run_dir = os.path.join(work, "run")
    cfg = os.path.join(work, "train.toml")
    preset = "tiny" if dry else "paper"
    with open(cfg, "w") as f:
        f.write(f'preset = "{preset}"\n[data]\nbatch_size = 4\n'
                f"[run]\niterations = {iterations}\nlog_period = 1\ncheckpoint_period = 1000000\n"
                "eval_period = 0\nfinal_eval = false\n")
    device = "cpu" if dry else "cuda:0"
    cmd = [bins["radfuse"], "train", "--data", data, "--config", cfg, "--out", run_dir, "--device", device, "--quiet"]
    t0 = time.time()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    poller = None if dry else MemoryPoller(proc.pid)
    try:
        out, _ = proc.communicate(timeout=timeout_train)
        code = proc.returncode
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        code = 124
    peak = poller.finish() if poller else None
    wall = time.time() - t0
    steps, rows = [], []
    metrics = os.path.join(run_dir, "metrics.jsonl")
    if os.path.exists(metrics):
        with open(metrics) as f:
            rows = [json.loads(line) for line in f if line.strip()]
        rows = [r for r in rows if "elapsed_s" in r]
        steps = [b["elapsed_s"] - a["elapsed_s"] for a, b in zip(rows, rows[1:])]
    warm = steps[2:] if len(steps) > 3 else steps
    step_ms = statistics.median(warm) * 1000 if warm else None
    ok = code == 0 and step_ms is not None
    data_out = dict(config=preset, batch_size=4, iterations=iterations, device=device, wall_s=round(wall, 1),
                    step_ms=step_ms, steps_ms=[round(s * 1000, 1) for s in steps],
                    first_step_s=rows[0]["elapsed_s"] if rows else None, peak_gpu_memory_mib=peak,
                    floor_150ms=(step_ms is not None and step_ms <= 150.0))
    if ok:
        summary = (f"{preset} batch 4 on {device}: {step_ms:.0f} ms/step (median of {len(warm)} after warm-up; "
                   f"first {rows[0]['elapsed_s']:.1f} s), peak GPU memory "
                   f"{'%.0f MiB' % peak if peak is not None else 'n/a'}; floor <= 150 ms "
                   f"{'met' if data_out['floor_150ms'] else 'NOT met'}")
    else:
        summary = f"radfuse train exit {code}:\n{tail(out)}"
    chk.done(ok, summary, **data_out)
    report["paper_step_ms"] = step_ms
    report["peak_gpu_memory_mib"] = peak

    chk = Check(report, "eval")
    if not ok:
        return chk.done(False, "skipped: training failed")
    code, out = run([bins["radfuse"], "eval", "--data", data, "--checkpoint", run_dir, "--out",
                     os.path.join(work, "eval"), "--device", device], env, timeout_eval)
    m = re.search(r"\((\d+) frames, ([0-9.]+) frames/s\)", out)
    fps = float(m.group(2)) if m else None
    ok = code == 0 and fps is not None
    report["frames_per_second"] = fps
    summary = f"{m.group(1)} frames at {fps:.1f} frames/s on {device}" if ok else f"radfuse eval exit {code}:\n{tail(out)}"
    return chk.done(ok, summary, frames_per_second=fps, frames=int(m.group(1)) if m else None)


def data_parallel(report, bins, env, work, data, timeout):
    """`radfuse train --gpus 1`: the launcher, NCCL's rendezvous and collectives on one rank."""
    chk = Check(report, "train/gpus1")
    run_dir = os.path.join(work, "run-gpus1")
    cfg = os.path.join(work, "gpus1.toml")
    with open(cfg, "w") as f:
        f.write('preset = "tiny"\n[data]\nbatch_size = 2\n'
                "[run]\niterations = 3\nlog_period = 1\ncheckpoint_period = 3\neval_period = 0\nfinal_eval = false\n")
    cmd = [bins["radfuse"], "train", "--gpus", "1", "--data", data, "--config", cfg, "--out", run_dir, "--quiet"]
    t0 = time.time()
    code, out = run(cmd, env, timeout)
    rows = []
    metrics = os.path.join(run_dir, "metrics.jsonl")
    if os.path.exists(metrics):
        with open(metrics) as f:
            rows = [json.loads(line) for line in f if line.strip()]
    ckpt = os.path.exists(os.path.join(run_dir, "checkpoints", "iter_0000003", "model.safetensors"))
    ok = code == 0 and ckpt and len(rows) == 3
    summary = (f"3 iterations on 1 rank in {time.time() - t0:.1f} s, checkpoint written"
               if ok else f"radfuse train --gpus 1 exit {code}, {len(rows)} metrics rows, checkpoint {ckpt}:\n{tail(out)}")
    return chk.done(ok, summary, rows=len(rows), checkpoint=ckpt)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", default=os.path.join(HERE, "bundle.tar.xz"))
    ap.add_argument("--out", default=os.environ.get("OUT", "gpu-check-out"))
    ap.add_argument("--dry-run-cpu", action="store_true", help="check the logic on a machine without a GPU")
    ap.add_argument("--lib-path", default="", help="extra LD_LIBRARY_PATH folders, first")
    ap.add_argument("--iterations", type=int, default=12, help="training iterations (default 12)")
    ap.add_argument("--budget", type=float, default=None,
                    help="seconds for the whole check (default 330; 1800 with --dry-run-cpu)")
    args = ap.parse_args()
    if args.budget is None:
        args.budget = 1800.0 if args.dry_run_cpu else 330.0
    start = time.time()
    left = lambda reserve=0.0: args.budget - (time.time() - start) - reserve
    dry = args.dry_run_cpu
    os.makedirs(args.out, exist_ok=True)
    report = Report(os.path.join(args.out, "gpu.json"))
    work = tempfile.mkdtemp(prefix="radfuse-gpu-check-")
    with tarfile.open(args.bundle, "r:xz") as tar:
        try:
            tar.extractall(work, filter="data")
        except TypeError:  # Python before 3.11.4 has no extraction filters
            tar.extractall(work)
    bundle = os.path.join(work, "bundle")
    with open(os.path.join(bundle, "manifest.json")) as f:
        report["manifest"] = json.load(f)
    bins = {n: os.path.join(bundle, "bin", n) for n in
            ("radfuse", "depthwise_device", "roi_align_device", "bench_depthwise", "bench_rpn_obb")}
    data = os.path.join(bundle, "data", "prepared")

    env = dict(os.environ)
    lib_dirs = [d for d in args.lib_path.split(":") if d] + ([] if dry else find_cuda_libs())
    env["LD_LIBRARY_PATH"] = ":".join(lib_dirs + [p for p in env.get("LD_LIBRARY_PATH", "").split(":") if p])
    env.setdefault("CUDA_CACHE_MAXSIZE", str(4 << 30))  # keep candle's JIT-compiled PTX between runs
    env.setdefault("RUST_BACKTRACE", "1")
    report["card"] = card_info(dry)
    report["mode"] = "dry-run-cpu" if dry else "gpu"
    report["lib_dirs"] = lib_dirs
    print(f"gpu-check: card {report['card'].get('name')} (driver {report['card'].get('driver', 'n/a')}), "
          f"torch {report['card'].get('torch')}, bundle {report['manifest'].get('commit', '?')[:12]}", flush=True)

    results = []
    chk = Check(report, "libraries")
    code, out = run(["ldd", bins["radfuse"]], env, 30)
    missing = [line.split()[0] for line in out.splitlines() if "not found" in line]
    found = {n: next((line.split("=>")[1].split("(")[0].strip() for line in out.splitlines()
                      if line.strip().startswith(n) and "=>" in line), None) for n in NEEDED}
    ok = code == 0 and not missing
    results.append(chk.done(ok, ("all resolve: " + ", ".join(f"{n} -> {p}" for n, p in found.items() if p))
                            if ok else f"missing {missing} (searched {lib_dirs})", resolved=found))
    if ok:
        results.append(opcheck(report, "ops/depthwise", bins["depthwise_device"], env, dry, min(150, left(150))))
        results.append(opcheck(report, "ops/roi_align", bins["roi_align_device"], env, dry, min(90, left(120))))
        if not dry:
            results.append(time_depthwise(report, bins, env, work, min(120, left(100))))
            results.append(time_roi(report, bins, env, work, min(50, left(80))))
        train_budget = min(150 if not dry else 900, left(30))
        results.append(train_and_eval(report, bins, env, work, data, dry,
                                      2 if dry else args.iterations, train_budget, max(20, min(60, left(5)))))
        if not dry:
            results.append(data_parallel(report, bins, env, work, data, max(20, min(60, left(0)))))
    report["seconds"] = round(time.time() - start, 1)
    report["passed"] = all(results)
    report.save()
    print(f"gpu-check: {'ALL PASS' if report['passed'] else 'FAILED'} in {report['seconds']:.0f} s; "
          f"wrote {report.path}", flush=True)
    shutil.rmtree(work, ignore_errors=True)
    return 0 if report["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
