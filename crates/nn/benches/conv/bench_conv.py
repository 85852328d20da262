#!/usr/bin/env python3
"""Side-by-side benchmark: gazeline's 3x3 convolution (Rust, candle custom op) against
PyTorch's CPU convolution, same shapes, same loss, same thread count, in one run.

Runs ROUNDS rounds; in each round the Rust binary and the PyTorch script run back to back
(order alternating), each timing the median of REPS runs after a warm-up. Reports, for each
row, the median over rounds and the ratio gazeline / PyTorch (below 1: gazeline faster).

Usage: python crates/nn/benches/conv/bench_conv.py [--rounds 3] [--reps 3] [--batch 1120]
           [--threads 2] [--candle] [--bin target/release/examples/bench_conv]
           [--torch-python PYTHON] [--markdown out.md]
"""
import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
# The workspace root (HERE is crates/nn/benches/conv); its target/ holds every crate's examples.
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(HERE))))


def loadavg():
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def run_jsonl(cmd, env):
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return [json.loads(l) for l in out.splitlines() if l.startswith("{")]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=1120)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--what", default="all")
    ap.add_argument("--candle", action="store_true", help="also time candle's own conv2d (slow)")
    ap.add_argument("--bin", default=os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target")), "release", "examples", "bench_conv"))
    ap.add_argument("--torch-python", default=sys.executable)
    ap.add_argument("--markdown", help="also write the table to this file")
    a = ap.parse_args()

    env = dict(os.environ)
    env["RAYON_NUM_THREADS"] = str(a.threads)
    env["OMP_NUM_THREADS"] = str(a.threads)
    common = ["--batch", str(a.batch), "--reps", str(a.reps), "--what", a.what]
    rust = [a.bin] + common
    torch = [a.torch_python, os.path.join(HERE, "torch_conv.py"), "--threads", str(a.threads)] + common
    sides = {"fast": rust + ["--impl", "fast"], "torch": torch}
    if a.candle:
        sides["candle"] = rust + ["--impl", "candle"]

    results = {}  # (impl, what) -> {"fwd_s": [..], "fwdbwd_s": [..]}
    loads = [loadavg()]
    torch_version = "?"
    t0 = time.time()
    for r in range(a.rounds):
        order = list(sides) if r % 2 == 0 else list(reversed(list(sides)))
        for name in order:
            for row in run_jsonl(sides[name], env):
                key = (name, row["what"])
                d = results.setdefault(key, {"fwd_s": [], "fwdbwd_s": []})
                d["fwd_s"].append(row["fwd_s"])
                d["fwdbwd_s"].append(row["fwdbwd_s"])
                if name == "torch":
                    torch_version = row.get("torch", "?")
        loads.append(loadavg())
        print(f"round {r + 1}/{a.rounds} done, load average {loads[-1]}", file=sys.stderr)

    whats = []
    for (_, w) in results:
        if w not in whats:
            whats.append(w)
    med = lambda name, w, k: statistics.median(results[(name, w)][k]) if (name, w) in results else None

    env_keys = ["RAYON_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE",
                "MKL_NUM_THREADS", "CANDLE_NUM_THREADS", "MALLOC_ARENA_MAX", "GLIBC_TUNABLES"]
    lines = []
    lines.append(f"batch {a.batch}, {a.threads} threads, {a.rounds} rounds x {a.reps} reps (median), "
                 f"torch {torch_version}, {platform.processor() or platform.machine()}, "
                 f"{os.cpu_count()} CPUs, {time.time() - t0:.0f} s")
    lines.append("load average (1/5/15 min) before and after each round: " + " | ".join(loads))
    lines.append("env: " + ", ".join(f"{k}={env[k]}" for k in env_keys if k in env))
    lines.append("")
    hdr = "| shape | gazeline fwd (s) | torch fwd (s) | fwd ratio | gazeline fwd+bwd (s) | torch fwd+bwd (s) | fwd+bwd ratio |"
    sep = "|---|---:|---:|---:|---:|---:|---:|"
    if a.candle:
        hdr += " candle fwd (s) | candle fwd+bwd (s) |"
        sep += "---:|---:|"
    lines += [hdr, sep]
    for w in whats:
        f, t = med("fast", w, "fwd_s"), med("torch", w, "fwd_s")
        fb, tb = med("fast", w, "fwdbwd_s"), med("torch", w, "fwdbwd_s")
        row = f"| {w} | {f:.3f} | {t:.3f} | {f / t:.2f} | {fb:.3f} | {tb:.3f} | {fb / tb:.2f} |"
        if a.candle:
            row += f" {med('candle', w, 'fwd_s'):.3f} | {med('candle', w, 'fwdbwd_s'):.3f} |"
        lines.append(row)
    text = "\n".join(lines)
    print(text)
    if a.markdown:
        with open(a.markdown, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
