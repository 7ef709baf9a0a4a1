"""Sizes for model/README.md: parameters, FLOPs (PyTorch's FLOP counter on one forward pass,
matmuls and convolutions; multiply-add = 2 FLOPs), ONNX file size, and the CPU latency of the
exported file in ONNX Runtime.

    python -m hrmapnet.stats [--config tiny|nuscenes-r50] [--runs 20]
"""

import argparse
import os
import tempfile
import time

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from .export import build_model, export
from .model import INPUT_NAMES, example_inputs


def stats(config: str, runs: int):
    model = build_model(config)
    inputs = example_inputs(model.cfg)
    params = sum(p.numel() for p in model.parameters())
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(*inputs)
    flops = counter.get_total_flops()
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "m.onnx")
        export(model, path)
        size = os.path.getsize(path)
        import onnxruntime as ort

        opts = ort.SessionOptions()
        sess = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
        feeds = {n: t.numpy() for n, t in zip(INPUT_NAMES, inputs)}
        sess.run(None, feeds)
        times = []
        for _ in range(runs):
            t = time.perf_counter()
            sess.run(None, feeds)
            times.append(time.perf_counter() - t)
    return params, flops, size, float(np.median(times)), ort.__version__


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", action="append", choices=["tiny", "nuscenes-r50"])
    ap.add_argument("--runs", type=int, default=20)
    args = ap.parse_args(argv)
    for config in args.config or ["tiny", "nuscenes-r50"]:
        params, flops, size, latency, version = stats(config, args.runs)
        print(
            f"{config}: {params / 1e6:.2f} M parameters, {flops / 1e9:.1f} GFLOPs, ONNX {size / 1e6:.1f} MB, "
            f"ONNX Runtime {version} CPU ({torch.get_num_threads()} threads) median {latency * 1e3:.1f} ms"
        )


if __name__ == "__main__":
    main()
