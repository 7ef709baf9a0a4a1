"""Training with the paper's training-time global map (HRMapNet, Sec. 3.5), in process or held
by an HRMap server, on one worker or several (``torchrun``; gloo on CPU, NCCL on a GPU).

Per location one map, empty at the start of every epoch (on a server: a new map per epoch,
``PREFIX-eE-LOCATION``, the paper policy). Per step each worker takes its next frame, reads the
frame's priors from the map at its pose, trains on it, and uploads the frame's predictions
(score > 0.4, rasterized with the client's rule), or with probability ``gt_map_prob`` the
frame's ground truth rasterized (0, the default, is the paper's rule), then waits on a barrier,
so every upload of step ``s`` is in the map before any worker reads the priors of step
``s + 1``: a frame one worker saw is a prior for the others from the next step on.

The frames of an epoch are the drives (rendered sets, nuScenes scenes) interleaved one frame
from each in turn, each drive in time order, dealt to the workers round-robin: at every step
the workers hold consecutive frames, so their windows overlap and their uploads meet in one
map.
"""

import base64
import csv
import json
import os
import random
import re
import time

import numpy as np
import torch
import torch.distributed as dist

from .geometry import norm_to_ego
from .global_map import GlobalMap
from .losses import total_loss
from .map_server import PAPER_POLICY, LocalServer, MapServer, pack_raster
from .model import HRMapNet
from .raster import gt_raster, query_prior, rasterize
from .train import make_optimizer, make_schedule, targets_from_gt

SCORE_THRESHOLD = 0.4


def predictions_raster(scores, points):
    """Elements scoring above the threshold (MapTR's post-processing) as a local raster."""
    elements = []
    s = scores[0].detach().cpu().numpy()
    p = points[0].detach().cpu().numpy().astype(np.float64)
    for q, k in zip(*np.nonzero(s > SCORE_THRESHOLD)):
        elements.append((int(k), p[q]))
    return rasterize(elements)


def frame_inputs(frame, local_map, cfg, device="cpu"):
    """The model's inputs for one frame with the prior ``local_map`` (float32 0/1)."""
    pos, label, mask = query_prior(local_map.astype(np.uint8), cfg.prior_cells)
    tensors = (
        frame["images"],
        frame["ego2img"],
        torch.from_numpy(np.ascontiguousarray(local_map, dtype=np.float32)),
        torch.from_numpy(pos),
        torch.from_numpy(label),
        torch.from_numpy(mask),
    )
    return tuple(t.unsqueeze(0).to(device) for t in tensors)


def map_name(prefix: str, epoch: int, location: str) -> str:
    """The server map of a location in an epoch (DESIGN.md's map-name rule)."""
    loc = re.sub(r"[^A-Za-z0-9._-]", "_", os.path.basename(str(location).rstrip("/")) or "map")
    return f"{prefix}-e{epoch}-{loc}"[:128]


class InProcessMaps:
    """One ``GlobalMap`` per location in this process (a single worker only)."""

    def __init__(self):
        self.maps = {}

    def begin_epoch(self, epoch, locations):
        self.maps = {loc: GlobalMap(**PAPER_POLICY) for loc in locations}

    def name(self, location):
        return location

    def local_map(self, location, x, y, yaw):
        return self.maps[location].local_map(x, y, yaw)

    def upload(self, location, vehicle_id, upload_id, timestamp_ns, x, y, yaw, raster):
        self.maps[location].update(x, y, yaw, raster)
        return 0


class ServerMaps:
    """The maps on an HRMap server: rank 0 creates each epoch's maps, every worker reads and
    writes them."""

    def __init__(self, server: MapServer, prefix: str, rank: int):
        self.server, self.prefix, self.rank = server, prefix, rank
        self.epoch = None

    def begin_epoch(self, epoch, locations):
        self.epoch = epoch
        if self.rank == 0:
            for loc in sorted(locations):
                self.server.create_map(map_name(self.prefix, epoch, loc))

    def name(self, location):
        return map_name(self.prefix, self.epoch, location)

    def local_map(self, location, x, y, yaw):
        return self.server.local_map(self.name(location), x, y, yaw)

    def upload(self, location, vehicle_id, upload_id, timestamp_ns, x, y, yaw, raster):
        return self.server.upload(self.name(location), vehicle_id, upload_id, timestamp_ns, x, y, yaw, raster)


def epoch_order(data):
    """Indices of one epoch: the drives interleaved, each in time order."""
    drives = data.drives() if hasattr(data, "drives") else [list(range(len(data)))]
    order = []
    for k in range(max((len(d) for d in drives), default=0)):
        order += [d[k] for d in drives if k < len(d)]
    return order


class _Layers(torch.nn.Module):
    """``forward`` = ``HRMapNet.forward_layers``, so DistributedDataParallel sees the step."""

    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, *inputs):
        return self.model.forward_layers(*inputs)


class Dist:
    """The process group when started by torchrun (``WORLD_SIZE`` > 1), else one worker."""

    def __init__(self):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.device = "cpu"
        if self.world > 1:
            backend = "nccl" if torch.cuda.is_available() else "gloo"
            dist.init_process_group(backend)
            if backend == "nccl":
                local = int(os.environ.get("LOCAL_RANK", "0"))
                torch.cuda.set_device(local)
                self.device = f"cuda:{local}"
        elif torch.cuda.is_available():
            self.device = "cuda"

    def barrier(self):
        if self.world > 1:
            dist.barrier()

    def broadcast(self, value):
        if self.world == 1:
            return value
        box = [value]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def close(self):
        if self.world > 1:
            dist.destroy_process_group()


def evaluate(model, frames, cfg, device="cpu"):
    """Chamfer mAP of ``model`` on ``frames`` (a list of frame dicts) with an empty prior and
    with the oracle's prior (each frame's ground truth rasterized): ``(empty, oracle)``; the
    predictions kept as the replays keep them (``metrics.frame_record``)."""
    from .metrics import chamfer_ap, frame_record

    model.eval()
    results = []
    for oracle in (False, True):
        scored = []
        for frame in frames:
            prior = gt_raster(frame["gt"]).astype(np.float32) if oracle else np.zeros((3, 200, 100), np.float32)
            with torch.no_grad():
                scores, points = model(*frame_inputs(frame, prior, cfg, device))
            scored.append(frame_record(frame["gt"], scores[0].cpu().numpy(), points[0].cpu().numpy()))
        results.append(chamfer_ap(scored)[1])
    model.train()
    return tuple(results)


def train_with_map(
    cfg,
    data,
    epochs,
    lr=6e-4,
    log_every=50,
    map_server=None,
    gt_map_prob=0.0,
    seed=0,
    log_csv=None,
    trace=None,
    checkpoint=None,
    checkpoint_every=0,
    resume=False,
    val_frames=None,
    val_every=0,
    warmup_steps=500,
    max_steps=None,
    backbone_lr_mult=0.1,
):
    """Trains a fresh model (or resumes ``checkpoint``) on ``data``; returns ``(model, maps)``.

    ``map_server``: None (one in-process map per location), ``"local"`` (an ``hrmap-server``
    started here on a temporary SQLite file, stopped at the end) or a server's URL.
    ``trace``: a JSON-lines file each worker appends its steps to (the priors it read and the
    uploads it sent, bit-packed), for tests. ``val_frames``/``val_every``: rank 0 appends the
    Chamfer mAP with an empty and with the oracle's prior to ``log_csv`` every so many steps.
    ``backbone_lr_mult``: the backbone's learning rate over ``lr`` (MapTRv2's 0.1 is meant for
    a pretrained backbone).
    """
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and map_server is None:
        raise ValueError("several workers share one map only through a server: give --map-server")
    group = Dist()
    rank, world, device = group.rank, group.world, group.device
    torch.manual_seed(seed)
    model = HRMapNet(cfg).to(device)
    step_model = _Layers(model)
    if world > 1:
        # Some parameters get no gradient in some steps: the FPN's lateral convolution for C2 at
        # stride 8 (always), and the map's modules when a step has no prior (so even at stride 4;
        # without this the workers deadlock in the first such step).
        step_model = torch.nn.parallel.DistributedDataParallel(step_model, find_unused_parameters=True)
    order = epoch_order(data)
    per_worker = len(order) // world
    if per_worker == 0:
        raise ValueError(f"{len(order)} frames for {world} workers")
    total_steps = epochs * per_worker if max_steps is None else min(max_steps, epochs * per_worker)
    opt = make_optimizer(model, lr=lr, backbone_mult=backbone_lr_mult)
    sched = make_schedule(opt, total_steps, warmup_steps=min(warmup_steps, max(total_steps // 10, 1)))
    start = 0
    if resume and checkpoint and os.path.exists(checkpoint):
        state = torch.load(checkpoint, map_location=device, weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["schedule"])
        start = int(state["step"])
        if rank == 0:
            print(f"resumed from {checkpoint} at step {start}", flush=True)

    server = local = None
    if map_server is None:
        maps = InProcessMaps()
    else:
        url = map_server
        if map_server == "local":
            if rank == 0:
                local = LocalServer()
                url = local.url
            url = group.broadcast(url)
        server = MapServer(url)
        server.wait_ready()
        prefix = group.broadcast(f"train{os.getpid()}x{int(time.time())}")
        maps = ServerMaps(server, prefix, rank)
    locations = sorted({data.frame_location(i) if hasattr(data, "frame_location") else data[i]["location"] for i in order})
    # One draw a step decides a frame's upload; a resumed run replays the draws it skips.
    rng = random.Random(seed * 1000 + rank)
    if gt_map_prob > 0:
        for _ in range(start):
            rng.random()
    logf = None
    if rank == 0 and log_csv:
        new = not (resume and os.path.exists(log_csv))
        logf = open(log_csv, "w" if new else "a", newline="")
        writer = csv.writer(logf)
        if new:
            writer.writerow(["step", "epoch", "loss", "cls", "pts", "dir", "seconds", "val_map_empty", "val_map_oracle"])
    tracef = open(trace, "a") if trace else None
    t0 = time.time()
    try:
        step = start
        epoch = start // per_worker
        while step < total_steps:
            maps.begin_epoch(epoch, locations)
            group.barrier()
            mine = order[: per_worker * world][rank::world]
            model.train()
            for index in mine[step - epoch * per_worker :]:
                if step >= total_steps:
                    break
                frame = data[index]
                x, y, yaw = frame["pose"]
                loc = frame["location"]
                prior = maps.local_map(loc, x, y, yaw)
                inputs = frame_inputs(frame, prior, cfg, device)
                targets = [(c.to(device), p.to(device)) for c, p in targets_from_gt([frame["gt"]], cfg.num_points)]
                outputs = step_model(*inputs)
                loss, parts = total_loss(outputs, targets)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), 35.0)
                opt.step()
                sched.step()
                use_gt = gt_map_prob > 0 and rng.random() < gt_map_prob
                if use_gt:
                    raster = gt_raster(frame["gt"])
                else:
                    logits, norm_pts = outputs[-1]
                    raster = predictions_raster(torch.sigmoid(logits), norm_to_ego(norm_pts))
                t_ns = int(frame.get("timestamp_us", 0)) * 1000
                vehicle = f"trainer-{rank}"
                upload_id = f"e{epoch}-s{step}-r{rank}"
                seq = maps.upload(loc, vehicle, upload_id, t_ns, x, y, yaw, raster)
                if tracef:
                    record = {
                        "step": step,
                        "rank": rank,
                        "epoch": epoch,
                        "location": loc,
                        "map": maps.name(loc),
                        "pose": [x, y, yaw],
                        "prior": base64.b64encode(pack_raster(prior.astype(np.uint8))).decode(),
                        "upload": base64.b64encode(pack_raster(raster)).decode(),
                        "upload_is_gt": use_gt,
                        "seq": seq,
                    }
                    tracef.write(json.dumps(record) + "\n")
                    tracef.flush()
                group.barrier()
                step += 1
                if rank == 0:
                    logged = bool(log_every) and step % log_every == 0 or step == total_steps
                    validated = bool(val_frames) and bool(val_every) and (step % val_every == 0 or step == total_steps)
                    row = [step, epoch, float(loss.detach()), parts["cls"], parts["pts"], parts["dir"], round(time.time() - t0, 1), "", ""]
                    if validated:
                        empty, oracle = evaluate(model, val_frames, cfg, device)
                        row[7], row[8] = round(empty, 4), round(oracle, 4)
                        print(f"step {step}: val mAP empty {empty:.3f} oracle {oracle:.3f}", flush=True)
                    if logf and (logged or validated):
                        writer.writerow(row)
                        logf.flush()
                    if log_every and step % log_every == 0:
                        print(f"epoch {epoch} step {step}/{total_steps}: loss {float(loss.detach()):.4f} {parts} {time.time() - t0:.0f} s", flush=True)
                    if checkpoint and checkpoint_every and (step % checkpoint_every == 0 or step == total_steps):
                        tmp = checkpoint + ".tmp"
                        torch.save(
                            {
                                "model": model.state_dict(),
                                "optimizer": opt.state_dict(),
                                "schedule": sched.state_dict(),
                                "step": step,
                                "config": cfg.name,
                            },
                            tmp,
                        )
                        os.replace(tmp, checkpoint)
            epoch += 1
        group.barrier()
    finally:
        if logf:
            logf.close()
        if tracef:
            tracef.close()
        if server:
            server.close()
        if local:
            local.close()
        group.close()
    return model.cpu(), maps
