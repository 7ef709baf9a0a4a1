"""ONNX export of HRMapNet (the dynamo exporter, opset 18) with the contract's names, and a
parity check of the file in ONNX Runtime against PyTorch.

    python -m hrmapnet.export --config tiny|nuscenes-r50 --out FILE.onnx [--seed 0]
        [--weights STATE_DICT.pt] [--image-size H,W] [--no-check]
"""

import argparse
import os
import sys

import numpy as np
import torch

from .config import get_config
from .model import INPUT_NAMES, OUTPUT_NAMES, HRMapNet, example_inputs

OPSET = 18


def build_model(config: str, seed: int = 0, weights=None, **overrides) -> HRMapNet:
    """A model in eval mode: randomly initialised with ``seed``, or loaded from ``weights``."""
    torch.manual_seed(seed)
    model = HRMapNet(get_config(config, **overrides))
    if weights:
        model.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
    return model.eval()


def export(model: HRMapNet, path: str) -> None:
    """Writes ``path`` (weights embedded in the one file)."""
    inputs = example_inputs(model.cfg)
    with torch.no_grad():
        program = torch.onnx.export(
            model,
            inputs,
            dynamo=True,
            opset_version=OPSET,
            input_names=INPUT_NAMES,
            output_names=OUTPUT_NAMES,
            external_data=False,
            optimize=True,
            verify=False,
            report=False,
        )
    program.save(path, external_data=False)


def parity(model: HRMapNet, path: str, seeds=(1, 2), valid_cells=(600, 0)):
    """Max absolute difference of ONNX Runtime (CPU) against PyTorch on random inputs, per
    output: ``{"scores": d, "points": d}`` (worst over the runs)."""
    import onnxruntime as ort

    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    worst = {name: 0.0 for name in OUTPUT_NAMES}
    for seed, cells in zip(seeds, valid_cells):
        inputs = example_inputs(model.cfg, seed=seed, valid_cells=cells)
        with torch.no_grad():
            ref = model(*inputs)
        feeds = {n: t.numpy() for n, t in zip(INPUT_NAMES, inputs)}
        got = sess.run(OUTPUT_NAMES, feeds)
        for name, r, g in zip(OUTPUT_NAMES, ref, got):
            worst[name] = max(worst[name], float(np.abs(r.numpy() - g).max()))
    return worst


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True, choices=["tiny", "nuscenes-r50"])
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights", help="a state dict saved by hrmapnet.train")
    ap.add_argument("--image-size", help="H,W instead of the config's")
    ap.add_argument("--no-check", action="store_true", help="skip the ONNX Runtime parity check")
    args = ap.parse_args(argv)
    overrides = {}
    if args.image_size:
        h, w = (int(v) for v in args.image_size.split(","))
        overrides = {"image_h": h, "image_w": w}
    model = build_model(args.config, args.seed, args.weights, **overrides)
    export(model, args.out)
    size = os.path.getsize(args.out)
    print(f"wrote {args.out} ({size / 1e6:.1f} MB, opset {OPSET})")
    if not args.no_check:
        diff = parity(model, args.out)
        print(f"ONNX Runtime vs PyTorch, max abs difference: {diff}")
        if max(diff.values()) > 1e-4:
            print("error: parity check failed (> 1e-4)", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
