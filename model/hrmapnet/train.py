"""Training: AdamW with MapTRv2's schedule (lr 6e-4, weight decay 0.01, backbone at 0.1x, linear
warmup from 1/3, cosine annealing to 1e-3 of the base), gradient clipping at 35, MapTR's losses on
every decoder layer.

``python -m hrmapnet.train --synthetic --steps 300`` overfits a synthetic batch (the test's run);
``--nuscenes DATAROOT`` trains on nuScenes through ``hrmapnet.data.nuscenes``.
"""

import argparse
import math
import time

import numpy as np
import torch

from .config import get_config
from .geometry import ego_to_norm
from .losses import total_loss
from .model import HRMapNet
from .synthetic import gt_fixed_points, synthetic_batch


def make_optimizer(model, lr: float = 6e-4, weight_decay: float = 0.01, backbone_mult: float = 0.1):
    backbone = [p for n, p in model.named_parameters() if n.startswith("backbone.")]
    rest = [p for n, p in model.named_parameters() if not n.startswith("backbone.")]
    return torch.optim.AdamW(
        [{"params": backbone, "lr": lr * backbone_mult}, {"params": rest, "lr": lr}],
        lr=lr,
        weight_decay=weight_decay,
    )


def make_schedule(optimizer, total_steps: int, warmup_steps: int = 500, warmup_ratio: float = 1.0 / 3, min_ratio: float = 1e-3):
    def factor(step):
        if step < warmup_steps:
            return warmup_ratio + (1 - warmup_ratio) * step / max(warmup_steps, 1)
        t = (step - warmup_steps) / max(total_steps - warmup_steps, 1)
        return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * min(t, 1.0)))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def targets_from_gt(gts, num_points: int):
    """GT per sample -> ``(classes int64 [G], normalized points [G, n, 2])``."""
    out = []
    for sample in gt_fixed_points(gts, num_points):
        classes = torch.tensor([c for c, _ in sample], dtype=torch.int64)
        pts = torch.tensor(np.stack([p for _, p in sample]), dtype=torch.float32)
        out.append((classes, ego_to_norm(pts)))
    return out


def train_steps(model, inputs, targets, steps, optimizer, schedule, clip=35.0, log_every=0):
    """Runs ``steps`` steps on one batch; returns the loss of every step."""
    history = []
    model.train()
    for step in range(steps):
        outputs = model.forward_layers(*inputs)
        loss, parts = total_loss(outputs, targets)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
        optimizer.step()
        schedule.step()
        history.append(float(loss.detach()))
        if log_every and step % log_every == 0:
            print(f"step {step}: loss {float(loss):.4f} {parts}", flush=True)
    return history


def overfit_synthetic(config: str = "tiny", steps: int = 300, batch: int = 2, seed: int = 0, lr: float = 1e-3, log_every: int = 0):
    """Trains a fresh model on one synthetic batch; returns ``(model, inputs, gts, history)``."""
    torch.manual_seed(seed)
    cfg = get_config(config)
    model = HRMapNet(cfg)
    inputs, gts = synthetic_batch(cfg, batch, seed=seed)
    targets = targets_from_gt(gts, cfg.num_points)
    opt = make_optimizer(model, lr=lr, backbone_mult=1.0)
    sched = make_schedule(opt, steps, warmup_steps=max(steps // 20, 1))
    history = train_steps(model, inputs, targets, steps, opt, sched, log_every=log_every)
    return model, inputs, gts, history


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--synthetic", action="store_true", help="overfit a synthetic batch")
    ap.add_argument("--nuscenes", metavar="DATAROOT", help="train on nuScenes at DATAROOT")
    ap.add_argument("--rendered", metavar="DIR", nargs="+", help="train on rendered data sets (hrmap render)")
    ap.add_argument("--steps", type=int, default=300, help="steps on the synthetic batch")
    ap.add_argument("--epochs", type=int, default=24, help="epochs on nuScenes or rendered data")
    ap.add_argument("--version", default="v1.0-trainval", help="nuScenes table folder")
    ap.add_argument("--scenes", help="a file of scene names, one per line (e.g. the train split)")
    ap.add_argument("--out", help="save the trained state dict here")
    args = ap.parse_args(argv)
    if args.rendered:
        from .data.train_nuscenes import train_rendered

        model, _ = train_rendered(args.config, args.rendered, epochs=args.epochs)
    elif args.nuscenes:
        from .data.train_nuscenes import train_nuscenes

        scenes = None
        if args.scenes:
            with open(args.scenes) as f:
                scenes = [line.strip() for line in f if line.strip()]
        model, _ = train_nuscenes(args.config, args.nuscenes, epochs=args.epochs, scenes=scenes, version=args.version)
    else:
        t = time.time()
        model, _, _, history = overfit_synthetic(args.config, args.steps, log_every=20)
        print(f"loss {history[0]:.4f} -> {history[-1]:.4f} in {time.time() - t:.0f} s")
    if args.out:
        torch.save(model.state_dict(), args.out)


if __name__ == "__main__":
    main()
