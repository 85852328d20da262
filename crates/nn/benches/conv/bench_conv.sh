#!/usr/bin/env bash
# Side-by-side convolution benchmark: gazeline's conv2d_k3 (Rust) vs PyTorch CPU, 2 threads.
# PyTorch is needed for the benchmark only (not for CI): TORCH_PYTHON names a python with torch
# (default: .venv-torch at the repo root: `python3 -m venv .venv-torch && .venv-torch/bin/pip install torch`).
# Extra arguments go to crates/nn/benches/conv/bench_conv.py (--rounds, --reps, --batch, --candle, --markdown FILE).
set -euo pipefail
cd "$(dirname "$0")/../../../.."
TORCH_PYTHON="${TORCH_PYTHON:-.venv-torch/bin/python}"
"$TORCH_PYTHON" -c "import torch" || { echo "no torch in $TORCH_PYTHON (pip install torch)"; exit 1; }
cargo build --release -p gazeline-nn --example bench_conv
uptime
exec python3 crates/nn/benches/conv/bench_conv.py --torch-python "$TORCH_PYTHON" --threads "${THREADS:-2}" "$@"
