"""An ONNX model on rendered data sets (``hrmap render``) through ONNX Runtime: Chamfer mAP
with an empty map and with the oracle's map (each frame's ground truth rasterized with the
client's rule: what a map built from the ground truth gives inside the window), and a picture
of one frame: the cameras, then the ground truth and the predictions without and with the map
in the bird's-eye view.

    python -m hrmapnet.heldout --model FILE.onnx DIR [DIR ...] [--figure OUT.png --frame I]

Prints ``{"frames": N, "empty": mAP, "oracle": mAP, "black_images": mAP}`` (the last: no map
and every image black, so the model has no evidence; near ``empty`` means the cameras barely
inform it). The predictions kept and the scoring are
the replays' (``metrics.frame_record``, ``metrics.chamfer_ap``).
"""

import argparse
import json
import sys

import numpy as np

from .data.rendered import RenderedDataset
from .metrics import chamfer_ap, closed, frame_record
from .raster import gt_raster, query_prior

CLASS_COLOURS = ("tab:orange", "tab:blue", "tab:red")


def _feeds(frame, prior):
    pos, label, mask = query_prior(prior.astype(np.uint8))
    return {
        "images": frame["images"].numpy()[None],
        "ego2img": frame["ego2img"].numpy()[None],
        "local_map": prior.astype(np.float32)[None],
        "prior_pos": pos[None],
        "prior_label": label[None],
        "prior_mask": mask[None],
    }


class OnnxModel:
    """A contract v1 model file in ONNX Runtime (CPU)."""

    def __init__(self, path: str, threads: int = 2):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        self.session = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])

    def __call__(self, frame, prior, black_images: bool = False):
        feeds = _feeds(frame, prior)
        if black_images:
            feeds["images"] = np.zeros_like(feeds["images"])
        scores, points = self.session.run(["scores", "points"], feeds)
        return scores[0], points[0]


def evaluate(model_path: str, data: RenderedDataset):
    """``{"frames", "empty", "oracle", "black_images"}``: Chamfer mAP without and with the
    oracle's map, and without the map with every camera image black (what the model predicts
    from no evidence at all: the closer to ``empty``, the less the cameras inform it)."""
    model = OnnxModel(model_path)
    result = {"frames": len(data)}
    empty = lambda f: np.zeros((3, 200, 100), np.uint8)  # noqa: E731
    runs = (("empty", empty, False), ("oracle", lambda f: gt_raster(f["gt"]), False), ("black_images", empty, True))
    for name, prior_of, black in runs:
        records = []
        for i in range(len(data)):
            frame = data[i]
            scores, points = model(frame, prior_of(frame), black)
            records.append(frame_record(frame["gt"], scores, points))
        result[name] = chamfer_ap(records)[1]
    return result


def figure(model_path: str, data: RenderedDataset, index: int, out_png: str, title: str = ""):
    """The picture of frame ``index``: its cameras; the ground truth, the predictions with an
    empty map and with the oracle's map (bird's-eye view, x forward up, y left)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = OnnxModel(model_path)
    frame = data[index]
    images = frame["images"].numpy()
    prior = gt_raster(frame["gt"])
    panels = [("ground truth", [(c, 1.0, p) for c, p in frame["gt"]], None)]
    for name, p in (("prediction, empty map", np.zeros_like(prior)), ("prediction, oracle's map", prior)):
        scores, points = model(frame, p)
        kept = frame_record([], scores, points)["pred"]
        panels.append((name, kept, p if p.any() else None))
    fig = plt.figure(figsize=(12, 6))
    n_cam = images.shape[0]
    for k in range(n_cam):
        ax = fig.add_subplot(2, max(n_cam, 3), k + 1)
        ax.imshow(np.transpose(images[k], (1, 2, 0)))
        ax.set_title(f"camera {k}")
        ax.axis("off")
    for j, (name, elements, local) in enumerate(panels):
        ax = fig.add_subplot(2, 3, 4 + j)
        if local is not None:
            # The map the model was given, faint: rows are x (forward), columns y (left).
            ax.imshow(local.max(axis=0), extent=(15, -15, -30, 30), cmap="Greys", alpha=0.25, vmin=0, vmax=1)
        for c, s, pts in elements:
            pts = closed(c, pts)
            ax.plot(pts[:, 1], pts[:, 0], color=CLASS_COLOURS[c], lw=1.5, alpha=min(1.0, 0.3 + s))
        ax.set_xlim(15, -15)
        ax.set_ylim(-30, 30)
        ax.set_aspect("equal")
        ax.set_title(name)
        ax.set_xlabel("y (m, left)")
        if j == 0:
            ax.set_ylabel("x (m, forward)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("dirs", nargs="+", help="rendered data sets")
    ap.add_argument("--figure", help="write the picture of --frame here")
    ap.add_argument("--frame", type=int, default=0)
    ap.add_argument("--title", default="")
    args = ap.parse_args(argv)
    data = RenderedDataset(args.dirs)
    if args.figure:
        if not 0 <= args.frame < len(data):
            ap.error(f"--frame {args.frame}: the sets have {len(data)} frames")
        figure(args.model, data, args.frame, args.figure, args.title)
    print(json.dumps(evaluate(args.model, data)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
