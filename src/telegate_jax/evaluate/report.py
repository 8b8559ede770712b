"""The evaluation report: metrics.json, table.md (the paper's layout: SR, E_plve,
E_mpjpe, E_mpjae per method and per category) and the plots (SR versus threshold,
expert switching, VAE prediction)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from telegate_jax import plots, robot
from telegate_jax.evaluate.metrics import THRESHOLDS
from telegate_jax.motion.library import FUTURE_OFFSETS

TABLE_METRICS = (("sr", "SR", "{:.1f}", 100.0), ("plve", "E_plve (mm/frame)", "{:.2f}", 1.0),
                 ("mpjpe", "E_mpjpe (mm)", "{:.2f}", 1.0), ("mpjae", "E_mpjae (rad)", "{:.3f}", 1.0))
CATEGORY_LABELS = {"walk": "Walk", "run": "Run", "dance": "Dance", "martial_arts": "Martial arts",
                   "fall_recovery": "Fall recovery", "jump": "Jump"}


def _fmt(ms: dict, fmt: str, scale: float, pct=False) -> str:
    m, s = ms["mean"] * scale, ms["std"] * scale
    if not math.isfinite(m):
        return "–"
    return f"{fmt.format(m)}±{fmt.format(s)}" + ("%" if pct else "")


def _row(label: str, metrics: dict, which: str) -> str:
    cells = []
    for key, _, fmt, scale in TABLE_METRICS:
        ms = metrics["sr"] if key == "sr" else metrics[which][key]
        cells.append(_fmt(ms, fmt, scale, pct=key == "sr"))
    return f"| {label} | " + " | ".join(cells) + " |"


def _header(first: str) -> list:
    names = [f"{name} {'↑' if key == 'sr' else '↓'}" for key, name, _, _ in TABLE_METRICS]
    return [f"| {first} | " + " | ".join(names) + " |", "|---|" + "---|" * len(TABLE_METRICS)]


def table_markdown(results: dict, protocol: dict) -> str:
    """table.md: methods (overall), then each run by category, on successful segments and on
    all frames; then switching and VAE tables where they apply."""
    lines = ["# Tracking evaluation", "",
             f"Motions: {protocol['motions']} ({protocol['segments']} segments); "
             f"{protocol['seeds']} seeds, mean±std over seeds; observation noise "
             f"x{protocol['noise_scale']:g}, randomisation x{protocol['randomize_scale']:g}, "
             f"pushes {'on' if protocol['pushes'] else 'off'}. "
             "Errors on the frames of successful segments; the second table on all frames.", ""]
    for which, title in (("success", "successful segments"), ("all", "all frames")):
        lines += [f"## Methods ({title})", ""] + _header("Method")
        lines += [_row(name, r["summary"]["overall"], which) for name, r in results.items()] + [""]
    for name, r in results.items():
        lines += [f"## {name} by category (successful segments)", ""] + _header("Category")
        for cat, m in r["summary"]["categories"].items():
            lines.append(_row(CATEGORY_LABELS.get(cat, cat), m, "success"))
        lines += [_row("**Overall**", r["summary"]["overall"], "success"), ""]
    gated = {n: r for n, r in results.items() if "switching" in r["summary"]["overall"]
             and r["meta"]["gated"]}
    if gated:
        lines += ["## Switching smoothness (mean |Δ q_target|, deg/frame)", "",
                  "| Method | at switches | elsewhere | switches / steps | expert use |",
                  "|---|---|---|---|---|"]
        for name, r in gated.items():
            sw = r["summary"]["overall"]["switching"]
            use = ", ".join(f"{u:.2f}" for u in r["summary"]["overall"]["expert_use"]["mean"])
            at, other = _fmt(sw["at_switch"], "{:.2f}", 1), _fmt(sw["elsewhere"], "{:.2f}", 1)
            lines.append(f"| {name} | {at} | {other} | {sw['switches']['mean']:.0f} / "
                         f"{sw['steps']['mean']:.0f} | {use} |")
        lines.append("")
    prior = {n: r for n, r in results.items() if "vae" in r["summary"]["overall"]}
    if prior:
        offs = ", ".join(f"+{o}" for o in FUTURE_OFFSETS)
        lines += [f"## VAE prediction error of M_t^+ (frames {offs})", "",
                  "| Method | pelvis height (mm) | joint positions (rad) |", "|---|---|---|"]
        for name, r in prior.items():
            v = r["summary"]["overall"]["vae"]
            h = " / ".join(f"{x:.1f}" for x in v["pelvis_height_mm"]["mean"])
            q = " / ".join(f"{x:.3f}" for x in v["joint_pos_rad"]["mean"])
            lines.append(f"| {name} | {h} | {q} |")
        lines.append("")
    return "\n".join(lines)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_report(results: dict, protocol: dict, out_dir, library) -> list:
    """metrics.json, table.md and the plots; returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    doc = {"protocol": protocol,
           "units": {"sr": "fraction", "mpjpe": "mm", "mpjae": "rad", "plve": "mm/frame",
                     "switching": "deg/frame", "thresholds": "m", "vae.pelvis_height_mm": "mm",
                     "vae.joint_pos_rad": "rad"},
           "thresholds_m": list(THRESHOLDS),
           "runs": {n: {"meta": r["meta"], **r["summary"], "segments": r["segments"]}
                    for n, r in results.items()}}
    (out / "metrics.json").write_text(json.dumps(_jsonable(doc), indent=1, allow_nan=False))
    (out / "table.md").write_text(table_markdown(results, protocol))
    written += [out / "metrics.json", out / "table.md"]
    curves = {n: r["summary"]["overall"]["sr_vs_threshold"] for n, r in results.items()}
    written.append(plots.sr_vs_threshold(THRESHOLDS, curves, out / "sr_vs_threshold.png"))
    gated = [n for n, r in results.items() if r["traces"]["switching"] is not None]
    for n in gated:
        r = results[n]
        tr = r["traces"]["switching"]
        sw = r["summary"]["overall"]["switching"]
        name = "switching.png" if len(gated) == 1 else f"switching_{n}.png"
        seg = tr["segment"]
        title = (f"{n}: {library.clip_names[int(library.seg_clip[seg])]} (segment {seg}); "
                 f"|Δq_target| {sw['at_switch']['mean']:.2f}°/frame at switches, "
                 f"{sw['elsewhere']['mean']:.2f} elsewhere")
        steps = int(tr["alive"].sum())
        written.append(plots.expert_switching(
            np.arange(steps) * robot.CONTROL_DT, tr["q_target"][:steps], tr["choice"][:steps],
            r["meta"]["num_experts"], out / name, title=title))
    prior = [n for n, r in results.items() if r["meta"]["prior"] and r["traces"]["vae"]]
    for n in prior:
        r = results[n]
        name = "vae_prediction.png" if len(prior) == 1 else f"vae_prediction_{n}.png"
        v = r["summary"]["overall"]["vae"]
        written.append(plots.vae_prediction(
            r["traces"]["vae"], out / name, dt=robot.CONTROL_DT, offsets=FUTURE_OFFSETS,
            title=(f"{n}: VAE prediction of M_t^+ (z = mu); MAE at +{FUTURE_OFFSETS[-1]}: pelvis "
                   f"height {v['pelvis_height_mm']['mean'][-1]:.1f} mm, "
                   f"joints {v['joint_pos_rad']['mean'][-1]:.3f} rad")))
    return written
