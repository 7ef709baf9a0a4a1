"""ONNX export of HRMapNet (the dynamo exporter, opset 18) with the contract's names, and a
parity check of the file in ONNX Runtime against PyTorch.

    python -m hrmapnet.export --config tiny|tiny-ground|nuscenes-r50 --out FILE.onnx [--seed 0]
        [--weights STATE_DICT.pt] [--image-size H,W] [--ablate aggregation-only|query-init-only]
        [--no-check]

``--ablate`` exports the same weights with one use of the map switched off at inference (the
paper's ablations, measured without retraining): ``aggregation-only`` never lets a prior cell
through to the query initialization (its gate stays closed: the no-prior path, bit for bit),
``query-init-only`` feeds the map feature aggregation an empty local map. The file keeps the
contract's inputs and shapes.
"""

import argparse
import os
import sys

import numpy as np
import torch

from .config import CONFIGS, get_config
from .model import INPUT_NAMES, OUTPUT_NAMES, HRMapNet, example_inputs

OPSET = 18
# The parity check's largest accepted differences: scores (probabilities), points (metres).
TOLERANCE = {"scores": 1e-4, "points": 1e-3}


def build_model(config: str, seed: int = 0, weights=None, **overrides) -> HRMapNet:
    """A model in eval mode: randomly initialised with ``seed``, or loaded from ``weights``."""
    torch.manual_seed(seed)
    model = HRMapNet(get_config(config, **overrides))
    if weights:
        model.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
    return model.eval()


class Ablated(torch.nn.Module):
    """``model`` with one use of the map switched off (see the module's docstring)."""

    KINDS = ("aggregation-only", "query-init-only")

    def __init__(self, model: HRMapNet, kind: str):
        super().__init__()
        if kind not in self.KINDS:
            raise ValueError(f"--ablate {kind}: one of {', '.join(self.KINDS)}")
        self.model, self.kind, self.cfg = model, kind, model.cfg

    def forward(self, images, ego2img, local_map, prior_pos, prior_label, prior_mask):
        # Data-dependent forms that are always false / zero, so the exporter keeps every input.
        if self.kind == "aggregation-only":
            prior_mask = prior_mask & (prior_pos < -2)
        else:
            local_map = torch.where(local_map > 2.0, local_map, torch.zeros_like(local_map))
        return self.model(images, ego2img, local_map, prior_pos, prior_label, prior_mask)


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
    ap.add_argument("--config", required=True, choices=sorted(CONFIGS))
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights", help="a state dict saved by hrmapnet.train")
    ap.add_argument("--image-size", help="H,W instead of the config's")
    ap.add_argument("--ablate", choices=Ablated.KINDS, help="switch one use of the map off")
    ap.add_argument("--no-check", action="store_true", help="skip the ONNX Runtime parity check")
    args = ap.parse_args(argv)
    overrides = {}
    if args.image_size:
        h, w = (int(v) for v in args.image_size.split(","))
        overrides = {"image_h": h, "image_w": w}
    model = build_model(args.config, args.seed, args.weights, **overrides)
    if args.ablate:
        model = Ablated(model, args.ablate).eval()
    export(model, args.out)
    size = os.path.getsize(args.out)
    print(f"wrote {args.out} ({size / 1e6:.1f} MB, opset {OPSET})")
    if not args.no_check:
        diff = parity(model, args.out)
        print(f"ONNX Runtime vs PyTorch, max abs difference: {diff}")
        # Scores are probabilities; points are metres up to 30, where float32 rounding through
        # a trained model's larger weights reaches about 1e-4 m.
        if diff["scores"] > TOLERANCE["scores"] or diff["points"] > TOLERANCE["points"]:
            print(f"error: parity check failed (tolerances {TOLERANCE})", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
