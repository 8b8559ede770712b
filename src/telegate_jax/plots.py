"""Plots of training runs. `python -m telegate_jax.plots learning-curve RUN [RUN ...] --out x.png`;
`python -m telegate_jax.plots compare RUN [RUN ...]` prints the same runs side by side as
markdown tables (SR, E_mpjpe and minutes at each evaluated update; the optimiser's
medians), what a recipe comparison reports; `python -m telegate_jax.plots optimiser RUN
[RUN ...] --out x.png` draws the optimiser's figures against updates (learning rate, KL,
value loss, gradient norm), where an adaptive-KL schedule that ran away shows. A RUN is a
run folder or a metrics.csv.

The learning curve shows, against env steps, the mean length of episodes that ended,
the per-step tracking reward, the mean tracked-body error (cm) and the failure share of
the training rollouts; and the success rate of the in-training evaluation
(`eval/sr`, the `telegate_jax.evaluate` protocol) twice: against env steps, with the
first run's wall-clock minutes since its process started (compile included) on the top
axis, and against those minutes directly, which compares runs of different speeds (for a
single run, with each motion category's SR dashed beside it).
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
import sys
from pathlib import Path

from telegate_jax import robot

PANELS = (("rollout/episode_length", "episode length (steps)", 1.0),
          ("rollout/tracking_reward", "tracking reward (sum of weighted terms)", 1.0),
          ("error/body_pos", "tracked-body error (cm)", 100.0),
          ("rollout/failure_rate", "share of ended episodes that failed", 1.0))
SR_KEY, MINUTES_KEY = "eval/sr", "time/wall_min"


def _metrics_path(run) -> Path:
    run = Path(run)
    return run if run.suffix == ".csv" else run / "metrics.csv"


def run_name(run) -> str:
    """A run's label: its folder's name, or a metrics CSV's file stem (its folder's name
    for a run folder's own metrics.csv)."""
    run = Path(run)
    if run.suffix != ".csv":
        return run.name
    return run.parent.name if run.stem == "metrics" and run.parent.name else run.stem


def read_metrics(run_dir) -> dict:
    path = _metrics_path(run_dir)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no metrics (is this a run folder?)")
    rows = list(csv.DictReader(open(path)))
    if not rows:
        raise ValueError(f"{path}: empty")
    return {k: [float(r[k]) if r[k] not in ("", None) else float("nan") for r in rows] for k in rows[0]}


# shares live in [0, 1]: a fixed axis keeps float noise on a constant share (1 - 6e-8) from
# being autoscaled into a plot of the noise
SHARE_PANELS = {"rollout/failure_rate"}


def _evaluated(m, x_key, sr_key=SR_KEY):
    """(x, SR %) at the updates that ran the in-training evaluation."""
    pts = [(x, 100.0 * y) for x, y in zip(m.get(x_key, []), m.get(sr_key, [])) if math.isfinite(y)]
    return [p[0] for p in pts], [p[1] for p in pts]


def _interp(x, xs, ys):
    """Piecewise-linear y(x) through (xs, ys), extended linearly at both ends."""
    if len(xs) < 2:
        return x * 0.0 + (ys[0] if ys else 0.0)
    import numpy as np

    x = np.asarray(x, float)
    y = np.interp(x, xs, ys)
    lo = (ys[1] - ys[0]) / max(xs[1] - xs[0], 1e-12)
    hi = (ys[-1] - ys[-2]) / max(xs[-1] - xs[-2], 1e-12)
    return np.where(x < xs[0], ys[0] + (x - xs[0]) * lo, np.where(x > xs[-1], ys[-1] + (x - xs[-1]) * hi, y))


def learning_curve_figure(run_dirs):
    """The learning curve's figure (2 x 3 panels, one line per run), not yet saved."""
    fig, axes = _pyplot().subplots(2, 3, figsize=(15, 7))
    panels = [axes[0, 0], axes[0, 1], axes[1, 0], axes[1, 1]]
    sr_steps, sr_minutes = axes[0, 2], axes[1, 2]
    first = None
    for run in run_dirs:
        m = read_metrics(run)
        name = run_name(run)
        steps = [s / 1e6 for s in m["env_steps"]]
        for ax, (key, _, scale) in zip(panels, PANELS, strict=True):
            if key in m:
                ax.plot(steps, [v * scale for v in m[key]], label=name)
        m["env_steps_m"] = steps
        x, sr = _evaluated(m, "env_steps_m")
        if x:
            sr_steps.plot(x, sr, marker="o", ms=3, label=name)
        x, sr = _evaluated(m, MINUTES_KEY)
        if x:
            sr_minutes.plot(x, sr, marker="o", ms=3, label=name)
        if len(run_dirs) == 1:   # one run: its categories' SR beside the overall one
            for key in (k for k in m if k.startswith(SR_KEY + "/")):
                x, sr = _evaluated(m, MINUTES_KEY, key)
                if x:
                    sr_minutes.plot(x, sr, ls="--", lw=1, label=key[len(SR_KEY) + 1:])
        if first is None and MINUTES_KEY in m:
            first = (steps, m[MINUTES_KEY])
    for ax, (key, label, _) in zip(panels, PANELS, strict=True):
        ax.set_title(label, fontsize=10)
        if key in SHARE_PANELS:
            ax.set_ylim(-0.02, 1.02)
    for ax in panels + [sr_steps]:
        ax.set_xlabel("env steps (M)")
    sr_steps.set_title("success rate, in-training evaluation (%)", fontsize=10)
    sr_minutes.set_title("success rate (%) against wall-clock time", fontsize=10)
    sr_minutes.set_xlabel("minutes since the process started (compile included)")
    for ax in (sr_steps, sr_minutes):
        ax.set_ylim(-2, 102)
        if not sr_steps.lines:   # runs with eval_every=0: say so, rather than empty axes
            ax.text(0.5, 0.5, "no in-training evaluation in these runs\n(--config.eval_every=0)",
                    transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.4")
    # the minutes axis labels the SR points; without any it would only crowd the empty panel
    if sr_steps.lines and first is not None and len(first[0]) >= 2:
        steps, minutes = first
        top = sr_steps.secondary_xaxis("top", functions=(lambda x: _interp(x, steps, minutes),
                                                         lambda t: _interp(t, minutes, steps)))
        top.set_xlabel("wall-clock minutes" + (f" ({run_name(run_dirs[0])})" if len(run_dirs) > 1 else ""),
                       fontsize=8)
        # ticks only where that run has minutes: beyond its last row (a longer second run
        # widens the axis) the mapping is an extrapolation, not a time the run took
        timed = [t for t in minutes if math.isfinite(t)]
        if timed:
            from matplotlib.ticker import MaxNLocator

            lo, hi = min(timed), max(timed)
            top.set_xticks([t for t in MaxNLocator(nbins=6).tick_values(lo, hi) if lo <= t <= hi])
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="y", useOffset=False)
    axes[0, 0].legend(fontsize=8)
    if sr_minutes.lines:
        sr_minutes.legend(fontsize=8)
    fig.tight_layout()
    return fig


def learning_curve(run_dirs, out) -> Path:
    return _save(learning_curve_figure(run_dirs), out)


# the optimiser's figures, each on a log axis: (key, title)
OPTIMISER_PANELS = (("opt/learning_rate", "learning rate"),
                    ("ppo/approx_kl", "KL, rollout policy to the updated one"),
                    ("ppo/clip_fraction", "clip fraction"),
                    ("loss/value", "value loss"),
                    ("opt/grad_norm", "gradient norm before clipping"),
                    ("policy/std", "policy std (mean over joints)"))


def optimiser_figure(run_dirs, lr_max=None, desired_kl=None):
    """The optimiser's figures against updates, one line per run (2 x 3 panels, log axes),
    with `lr_max` and `desired_kl` as dotted lines where given. A schedule that ran away
    reads at once: the rate pinned at its cap while the KL stays under target, the
    critic's loss rising and the policy's std falling fast."""
    fig, axes = _pyplot().subplots(2, 3, figsize=(15, 7))
    for run in run_dirs:
        m = read_metrics(run)
        for ax, (key, _) in zip(axes.flat, OPTIMISER_PANELS, strict=True):
            pts = [(u, v) for u, v in zip(m["update"], m.get(key, [])) if math.isfinite(v) and v > 0]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], lw=1, label=run_name(run))
    for ax, (key, title) in zip(axes.flat, OPTIMISER_PANELS, strict=True):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("update")
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.set_yscale("log")
        guide = {"opt/learning_rate": (lr_max, "lr_max"), "ppo/approx_kl": (desired_kl, "target")}.get(key)
        if guide and guide[0]:
            ax.axhline(guide[0], color="k", ls=":", lw=1, label=guide[1])
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return fig


def optimiser(run_dirs, out, lr_max=None, desired_kl=None) -> Path:
    return _save(optimiser_figure(run_dirs, lr_max, desired_kl), out)


# ---------------------------------------------------------------- run comparison

# the optimiser's settle point, a recipe comparison's second table: (column, key, scale, format)
MEDIAN_KEYS = (("s / update", "time/update_s", 1.0, ".2f"),
               ("learning rate", "opt/learning_rate", 1.0, ".2e"),
               ("KL", "ppo/approx_kl", 1.0, ".4f"),
               ("clip fraction", "ppo/clip_fraction", 1.0, ".3f"),
               ("policy std", "policy/std", 1.0, ".3f"),
               ("tracked-body error (cm)", "error/body_pos", 100.0, ".2f"))


def _fmt(v, fmt):
    return "-" if v is None or not math.isfinite(v) else format(v, fmt)


def compare_tables(runs, every: int = 0, since: int = 50) -> str:
    """Markdown tables of `runs` side by side: SR (%), E_mpjpe on successful segments (mm)
    and wall-clock minutes at every update any run evaluated (`every` > 0: those that are
    multiples of it), '-' where a run has none; then each run's medians of the optimiser's
    figures from update `since` on (the first updates hold the compile and the schedule's
    settling)."""
    ms = [(run_name(r), read_metrics(r)) for r in runs]
    # per run: evaluated update -> its row
    evaluated = [{int(u): i for i, (u, sr) in enumerate(zip(m["update"], m.get(SR_KEY, [])))
                  if math.isfinite(sr)} for _, m in ms]
    updates = sorted(set().union(*evaluated))
    if every > 0:
        updates = [u for u in updates if u % every == 0]
    if not updates:
        raise ValueError(f"{', '.join(map(str, runs))}: no in-training evaluation to compare")
    lines = ["| update | " + " | ".join(map(str, updates)) + " |",
             "|---|" + "---:|" * len(updates)]
    rows = (("SR (%)", SR_KEY, 100.0), ("E_mpjpe (mm)", "eval/mpjpe_mm", 1.0), ("minutes", MINUTES_KEY, 1.0))
    for label, key, scale in rows:
        for (name, m), rows_at in zip(ms, evaluated, strict=True):
            col = m.get(key)
            cells = [_fmt(col[rows_at[u]] * scale, ".1f") if col and u in rows_at else "-" for u in updates]
            lines.append(f"| {label}, {name} | " + " | ".join(cells) + " |")
    lines += ["", f"Medians from update {since} on (the peak learning rate: over every update):", "",
              "| run | updates | " + " | ".join(c[0] for c in MEDIAN_KEYS) + " | peak learning rate |",
              "|---|---:|" + "---:|" * (len(MEDIAN_KEYS) + 1)]
    for name, m in ms:
        keep = [i for i, u in enumerate(m["update"]) if u >= since]
        cells = []
        for _, key, scale, fmt in MEDIAN_KEYS:
            vals = [m[key][i] for i in keep if key in m and math.isfinite(m[key][i])]
            cells.append(_fmt(statistics.median(vals) * scale if vals else None, fmt))
        # a schedule that ran away early shows here, not in the medians
        rates = [v for v in m.get("opt/learning_rate", []) if math.isfinite(v)]
        cells.append(_fmt(max(rates) if rates else None, ".2e"))
        lines.append(f"| {name} | {int(m['update'][-1])} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- evaluation figures

def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    fig.clf()
    return out


def sr_vs_threshold(thresholds, curves: dict, out) -> Path:
    """SR (%) against the body-error threshold (m), one curve per run ({name: {"mean": [...],
    "std": [...]}}), shaded +- std over seeds: the paper's success-rate figure."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    x = [float(t) for t in thresholds]
    for name, c in curves.items():
        mean = [100.0 * v for v in c["mean"]]
        std = [100.0 * v for v in c["std"]]
        ax.plot(x, mean, marker="o", ms=3, label=name)
        ax.fill_between(x, [m - s for m, s in zip(mean, std)], [m + s for m, s in zip(mean, std)], alpha=0.2)
    ax.set_xlabel("failure threshold on the tracked-body error (m)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = _save(fig, out)
    plt.close(fig)
    return path


SWITCH_JOINTS = ("left_hip_pitch_joint", "left_knee_joint", "waist_pitch_joint",
                 "left_shoulder_pitch_joint", "right_elbow_joint")


def expert_switching(t, q_target, choice, num_experts: int, out, title="", joints=SWITCH_JOINTS) -> Path:
    """A clip's target joint positions (deg) over time with the expert in use as the
    background colour: do the commands jump when the gate switches?"""
    import numpy as np

    plt = _pyplot()
    t, q, ch = np.asarray(t), np.degrees(np.asarray(q_target)), np.asarray(choice)
    fig, ax = plt.subplots(figsize=(10, 4))
    colours = plt.get_cmap("Pastel1" if num_experts <= 9 else "tab20")
    dt = float(t[1] - t[0]) if len(t) > 1 else robot.CONTROL_DT
    start = 0
    for i in range(1, len(ch) + 1):
        if i == len(ch) or ch[i] != ch[start]:
            ax.axvspan(t[start] - dt / 2, t[i - 1] + dt / 2, color=colours(int(ch[start]) % 9), lw=0)
            start = i
    for name in joints:
        ax.plot(t, q[:, robot.joint_index(name)], lw=1.2, label=name.replace("_joint", ""))
    from matplotlib.patches import Patch

    handles = ax.get_legend_handles_labels()[0] + [
        Patch(color=colours(k % 9), label=f"expert {k}") for k in range(num_experts)]
    ax.legend(handles=handles, fontsize=7, ncol=2, loc="upper right")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("target joint position (deg)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = _save(fig, out)
    plt.close(fig)
    return path


VAE_JOINTS = ("left_hip_pitch_joint", "left_knee_joint", "left_shoulder_pitch_joint")


def vae_prediction(traces: dict, out, *, dt=robot.CONTROL_DT, offsets=(5, 10, 20), title="",
                   joints=VAE_JOINTS) -> Path:
    """Predicted versus true future reference (the farthest offset of M_t^+) for one clip
    per category: pelvis height and a few joints. traces: {category: {"pred", "future":
    (T, 3, 70), "alive": (T,)}}."""
    import numpy as np

    REF_LAYOUT = robot.REF_LAYOUT
    plt = _pyplot()
    cols = [("pelvis height (m)", REF_LAYOUT["pelvis_height"][0], 1.0)] + [
        (f"{n.replace('_joint', '')} (deg)", REF_LAYOUT["joint_pos"][0] + robot.joint_index(n), 180 / np.pi)
        for n in joints]
    rows = list(traces)
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(3.2 * len(cols), 2.2 * len(rows) + 0.6),
                             squeeze=False)
    k = len(offsets) - 1
    for i, cat in enumerate(rows):
        tr = traces[cat]
        n = max(int(np.asarray(tr["alive"]).sum()), 1)
        t = (np.arange(n) + offsets[k]) * dt
        for j, (label, idx, scale) in enumerate(cols):
            ax = axes[i, j]
            ax.plot(t, np.asarray(tr["future"])[:n, k, idx] * scale, lw=1.2, label="true")
            ax.plot(t, np.asarray(tr["pred"])[:n, k, idx] * scale, lw=1.0, ls="--", label="VAE")
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(label, fontsize=9)
            if j == 0:
                ax.set_ylabel(cat, fontsize=9)
            if i == len(rows) - 1:
                ax.set_xlabel(f"time of the predicted frame t+{offsets[k]} (s)", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = _save(fig, out)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m telegate_jax.plots", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("learning-curve", help="the learning-curve PNG of one or more runs")
    s.add_argument("runs", nargs="+", help="run folders or metrics.csv files")
    s.add_argument("--out", required=True)
    c = sub.add_parser("compare", help="markdown tables of the runs side by side")
    c.add_argument("runs", nargs="+", help="run folders or metrics.csv files")
    c.add_argument("--every", type=int, default=0, help="only evaluated updates that are multiples of this")
    c.add_argument("--since", type=int, default=50, help="the medians' first update (default 50)")
    o = sub.add_parser("optimiser", help="the optimiser's figures against updates, one or more runs")
    o.add_argument("runs", nargs="+", help="run folders or metrics.csv files")
    o.add_argument("--out", required=True)
    o.add_argument("--lr-max", type=float, default=None, help="draw this learning-rate cap")
    o.add_argument("--desired-kl", type=float, default=None, help="draw this KL target")
    args = p.parse_args(argv)
    try:
        if args.command == "compare":
            print(compare_tables(args.runs, args.every, args.since), end="")
        elif args.command == "optimiser":
            print(f"wrote {optimiser(args.runs, args.out, args.lr_max, args.desired_kl)}")
        else:
            print(f"wrote {learning_curve(args.runs, args.out)}")
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
