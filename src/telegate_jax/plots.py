"""Plots of training runs. `python -m telegate_jax.plots learning-curve RUN [RUN ...] --out x.png`

The learning curve shows, against env steps, the mean length of episodes that ended,
the per-step tracking reward, the mean tracked-body error (cm) and the failure share.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

PANELS = (("rollout/episode_length", "episode length (steps)", 1.0),
          ("rollout/tracking_reward", "tracking reward (sum of weighted terms)", 1.0),
          ("error/body_pos", "tracked-body error (cm)", 100.0),
          ("rollout/failure_rate", "share of ended episodes that failed", 1.0))


def read_metrics(run_dir) -> dict:
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no metrics (is this a run folder?)")
    rows = list(csv.DictReader(open(path)))
    if not rows:
        raise ValueError(f"{path}: empty")
    return {k: [float(r[k]) if r[k] not in ("", None) else float("nan") for r in rows] for k in rows[0]}


def learning_curve(run_dirs, out) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    for run in run_dirs:
        m = read_metrics(run)
        steps = [s / 1e6 for s in m["env_steps"]]
        for ax, (key, label, scale) in zip(axes.flat, PANELS, strict=True):
            if key in m:
                ax.plot(steps, [v * scale for v in m[key]], label=Path(run).name)
            ax.set_title(label, fontsize=10)
            ax.set_xlabel("env steps (M)")
            ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m telegate_jax.plots", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("learning-curve")
    s.add_argument("runs", nargs="+")
    s.add_argument("--out", required=True)
    args = p.parse_args(argv)
    try:
        print(f"wrote {learning_curve(args.runs, args.out)}")
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
