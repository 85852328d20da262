"""PyTorch CPU side of the convolution benchmark: same shapes, same loss (sum of the output),
same timing (median of R runs after one warm-up) and same JSON lines as `bench_conv`.

Usage: python torch_conv.py [--batch N] [--reps R] [--what encoder|layers|all] [--threads T]
"""
import argparse
import json
import statistics
import time

import torch
import torch.nn.functional as F

ENCODER = [(3, 16, 2, 64, True), (16, 32, 1, 32, True), (32, 32, 2, 32, True),
           (32, 32, 1, 16, True), (32, 16, 1, 16, False)]


def timed(reps, f):
    f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=1120)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--what", default="all")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    ws, bs = [], []
    for ci, co, _, _, _ in ENCODER:
        bound = 1.0 / (ci * 9) ** 0.5
        ws.append((torch.rand(co, ci, 3, 3) * 2 - 1).mul_(bound).requires_grad_())
        bs.append((torch.rand(co) * 2 - 1).mul_(bound).requires_grad_())

    def layer(x, i):
        _, _, s, _, relu = ENCODER[i]
        y = F.conv2d(x, ws[i], bs[i], stride=s, padding=1)
        return F.relu(y) if relu else y

    def encoder(x):
        for i in range(len(ENCODER)):
            x = layer(x, i)
        return x

    meta = {"impl": "torch", "torch": torch.__version__, "threads": torch.get_num_threads()}
    if a.what in ("encoder", "all"):
        x = torch.randn(a.batch, 3, 64, 64)

        def fwd():
            with torch.no_grad():
                encoder(x)

        def fwdbwd():
            for p in ws + bs:
                p.grad = None
            encoder(x).sum().backward()

        print(json.dumps({**meta, "what": "encoder", "batch": a.batch,
                          "fwd_s": timed(a.reps, fwd), "fwdbwd_s": timed(a.reps, fwdbwd)}), flush=True)
    if a.what in ("step", "all"):
        x = torch.randn(a.batch, 3, 64, 64)

        def spatial_softmax(y):
            n, k, h, w = y.shape
            p = torch.softmax(y.reshape(n * k, h * w), dim=-1)
            lx, ly = torch.linspace(-1, 1, w), torch.linspace(-1, 1, h)
            pos = torch.stack([lx.repeat(h), ly.repeat_interleave(w)], dim=1)
            return (p @ pos).reshape(n, k, 2)

        def fwd():
            with torch.no_grad():
                spatial_softmax(encoder(x))

        def fwdbwd():
            for p in ws + bs:
                p.grad = None
            spatial_softmax(encoder(x)).sum().backward()

        print(json.dumps({**meta, "what": "encoder + spatial softmax", "batch": a.batch,
                          "fwd_s": timed(a.reps, fwd), "fwdbwd_s": timed(a.reps, fwdbwd)}), flush=True)
    if a.what in ("layers", "all"):
        for i, (ci, co, s, hw, relu) in enumerate(ENCODER):
            x = torch.randn(a.batch, ci, hw, hw)
            xin = x.clone().requires_grad_(i > 0)

            def fwd():
                with torch.no_grad():
                    layer(x, i)

            def fwdbwd():
                for p in ws + bs:
                    p.grad = None
                xin.grad = None
                layer(xin, i).sum().backward()

            name = f"L{i + 1} {ci}->{co} s{s} {hw}x{hw}" + (" +relu" if relu else "")
            print(json.dumps({**meta, "what": name, "batch": a.batch,
                              "fwd_s": timed(a.reps, fwd), "fwdbwd_s": timed(a.reps, fwdbwd)}), flush=True)


if __name__ == "__main__":
    main()
