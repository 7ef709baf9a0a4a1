"""The training curves as a picture: the loss of each logged step (and its running mean) and the validation Chamfer mAP
with an empty and with the oracle's prior (``train --log`` CSV).

    python -m hrmapnet.curves LOG.csv OUT.png
"""

import csv
import sys


def plot(log_csv: str, out_png: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(log_csv) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{log_csv} has no logged step")
    steps = [int(r["step"]) for r in rows]
    loss = [float(r["loss"]) for r in rows]
    val = [(int(r["step"]), float(r["val_map_empty"]), float(r["val_map_oracle"])) for r in rows if r["val_map_empty"]]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    # Each logged loss is one frame's: drawn faint, with the mean of the last 20 logged.
    a.plot(steps, loss, lw=0.5, alpha=0.3, label="one frame")
    window = 20
    mean = [sum(loss[max(0, i - window + 1) : i + 1]) / len(loss[max(0, i - window + 1) : i + 1]) for i in range(len(loss))]
    a.plot(steps, mean, lw=1.5, label=f"mean of the last {window} logged")
    a.legend()
    a.set_yscale("log")
    a.set_xlabel("step (per worker)")
    a.set_ylabel("training loss (all decoder layers)")
    a.grid(alpha=0.3)
    if val:
        b.plot([v[0] for v in val], [v[1] for v in val], "o-", label="empty map")
        b.plot([v[0] for v in val], [v[2] for v in val], "s-", label="oracle map")
        b.legend()
    b.set_xlabel("step (per worker)")
    b.set_ylabel("validation Chamfer mAP (generated worlds)")
    b.set_ylim(0, 1)
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    plot(sys.argv[1], sys.argv[2])
