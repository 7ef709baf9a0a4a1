"""Training: AdamW with MapTRv2's schedule (lr 6e-4, weight decay 0.01, backbone at 0.1x, linear
warmup from 1/3, cosine annealing to 1e-3 of the base), gradient clipping at 35, MapTR's losses on
every decoder layer.

``python -m hrmapnet.train --synthetic --steps 300`` overfits a synthetic batch (the test's run);
``--nuscenes DATAROOT`` trains on nuScenes through ``hrmapnet.data.nuscenes``, ``--rendered DIR
...`` on ``hrmap render``'s data sets, both with the training-time global map in process or, with
``--map-server URL|local``, held by an HRMap server (``hrmapnet.train_loop``; under ``torchrun
--nproc-per-node N`` every worker reads and writes the same server-held maps).
"""

import argparse
import os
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
        if not sample:  # a frame with nothing in its window: every query is a negative
            out.append((classes, torch.zeros(0, num_points, 2)))
            continue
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
    ap.add_argument("--map-server", metavar="URL|local", help="the training-time map on an HRMap server (local: one started here on a temporary SQLite file)")
    ap.add_argument("--gt-map-prob", type=float, default=0.0, help="probability that a frame uploads its ground truth instead of its predictions (0: the paper's rule)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lr", type=float, default=6e-4)
    ap.add_argument("--warmup-steps", type=int, default=500)
    ap.add_argument("--backbone-lr-mult", type=float, default=0.1, help="the backbone's learning rate over --lr (MapTRv2's 0.1 assumes a pretrained backbone)")
    ap.add_argument("--max-steps", type=int, help="stop after this many steps (the schedule ends there)")
    ap.add_argument("--threads", type=int, help="torch threads per worker (default: the cores over the workers)")
    ap.add_argument("--log-csv", metavar="CSV", help="rank 0's loss (and validation mAP) per logged step")
    ap.add_argument("--log-every", type=int, default=50)
    ap.add_argument("--val", metavar="DIR", nargs="+", help="rendered validation sets (never the held-out logs)")
    ap.add_argument("--val-every", type=int, default=0, help="validation mAP every so many steps")
    ap.add_argument("--val-frames", type=int, default=60, help="validation frames (evenly spaced)")
    ap.add_argument("--checkpoint", help="save model, optimizer and schedule here")
    ap.add_argument("--checkpoint-every", type=int, default=500)
    ap.add_argument("--resume", action="store_true", help="continue from --checkpoint when it exists")
    ap.add_argument("--image-size", help="H,W instead of the config's (tests)")
    ap.add_argument("--trace", help="append every step's prior and upload (JSON lines; tests)")
    args = ap.parse_args(argv)
    if not 0.0 <= args.gt_map_prob <= 1.0:
        ap.error(f"--gt-map-prob {args.gt_map_prob} is not a probability")
    if not args.backbone_lr_mult >= 0.0:
        ap.error(f"--backbone-lr-mult {args.backbone_lr_mult}: expected 0 (a frozen backbone) or more")
    if args.threads or args.rendered or args.nuscenes:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        torch.set_num_threads(args.threads or max(1, (os.cpu_count() or 1) // world))
    options = dict(
        map_server=args.map_server,
        gt_map_prob=args.gt_map_prob,
        seed=args.seed,
        log_csv=args.log_csv,
        trace=args.trace,
        checkpoint=args.checkpoint,
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        warmup_steps=args.warmup_steps,
        max_steps=args.max_steps,
        backbone_lr_mult=args.backbone_lr_mult,
    )
    overrides = {}
    if args.image_size:
        h, w = (int(v) for v in args.image_size.split(","))
        overrides = {"image_h": h, "image_w": w}
    if args.rendered:
        from .data.rendered import RenderedDataset
        from .data.train_nuscenes import train_rendered

        if args.val:
            val = RenderedDataset(args.val)
            count = min(args.val_frames, len(val))
            options["val_frames"] = [val[i * len(val) // count] for i in range(count)]
            options["val_every"] = args.val_every
        model, _ = train_rendered(args.config, args.rendered, epochs=args.epochs, lr=args.lr, log_every=args.log_every, overrides=overrides, **options)
    elif args.nuscenes:
        from .data.train_nuscenes import train_nuscenes

        scenes = None
        if args.scenes:
            with open(args.scenes) as f:
                scenes = [line.strip() for line in f if line.strip()]
        model, _ = train_nuscenes(args.config, args.nuscenes, epochs=args.epochs, scenes=scenes, version=args.version, lr=args.lr, log_every=args.log_every, overrides=overrides, **options)
    else:
        t = time.time()
        model, _, _, history = overfit_synthetic(args.config, args.steps, log_every=20)
        print(f"loss {history[0]:.4f} -> {history[-1]:.4f} in {time.time() - t:.0f} s")
    if args.out and int(os.environ.get("RANK", "0")) == 0:
        torch.save(model.state_dict(), args.out)


if __name__ == "__main__":
    main()
