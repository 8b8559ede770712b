"""Export a trained run as plain numpy weights for the numpy-only runtime (`deploy.py`).

    python -m telegate_jax.export --run runs/walk_run --out policy/ [--step N] [--force]

Writes two files into `--out` (refused if it is not empty, unless `--force`):

- `policy.npz`: float32 arrays with flat names, only what deployment runs:
  `expert{k}/actor/dense{i}/{kernel,bias}` (i = 0..5, the actor MLP in order),
  `expert{k}/encoder/...` (the VAE encoder up to mu: `embed`, `cls`, `pos`,
  `layer{l}/{ln1,attn/{query,key,value,out},ln2,ff1,ff2}`, `ln_out`, `head`, `mu`;
  attention kernels keep flax's (in, heads, head_dim) / (heads, head_dim, out) shapes),
  and for a gated run `gate/dense{i}/{kernel,bias}`. No critic, no decoder, no log sigma.
- `policy.json`: format and version, kind ("expert" or "gate"), the robot (joint order,
  default pose, limits, kp/kd, torque limits), control (dt, physics dt, substeps, alpha,
  low-pass cutoff; the solver's iteration cap when training set one), the observation
  layout with offsets, history/future frame offsets, per-expert group and normaliser
  statistics (mean, std = sqrt(m2/count + 1e-4), count), the gate's normaliser, the
  network sizes, and where it came from (run folder name and step, never an absolute
  path). Constants that live in jax-importing modules are copied here so the runtime
  needs neither jax nor those modules.

Runs with the expert structure export as one expert (stage expert, and the DAgger
student); gated runs ("top1", the paper's gate, and "top2") as K experts + the gate. The
flax names are mapped explicitly (the feed-forward `Dense_1` runs before `Dense_0`), so
a renamed layer fails here, loudly, instead of exporting wrong weights.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
from pathlib import Path

import numpy as np

from telegate_jax import __version__, deploy, robot

LOWPASS_HZ = 37.5  # the paper's filter between the policy and the PD loop (Sec. V-E)
NORM_EPS = 1e-4    # ppo.normalizer.EPS (copied: importing it would pull jax in)


class ExportError(ValueError):
    pass


# ---------------------------------------------------------------- small pure pieces

def _np(x) -> np.ndarray:
    return np.asarray(x, np.float32)


def _get(tree, *keys, where=""):
    for k in keys:
        if not isinstance(tree, dict) or k not in tree:
            raise ExportError(f"{where}: parameter {'/'.join(keys)} not found (is this the network "
                              f"layout export.py knows?)")
        tree = tree[k]
    return tree


def _dense(tree, name, where):
    d = _get(tree, name, where=where)
    return {"kernel": _np(_get(d, "kernel", where=where)), "bias": _np(_get(d, "bias", where=where))}


def mlp_arrays(mlp_tree, prefix: str, where: str) -> dict:
    """`MLP_0/Dense_i` of a flax MLP -> {prefix/dense{i}/kernel|bias}."""
    names = sorted((k for k in mlp_tree if k.startswith("Dense_")), key=lambda k: int(k.split("_")[1]))
    if not names:
        raise ExportError(f"{where}: no Dense layers in the MLP")
    out = {}
    for i, name in enumerate(names):
        for leaf, a in _dense(mlp_tree, name, where).items():
            out[f"{prefix}/dense{i}/{leaf}"] = a
    return out


def encoder_arrays(enc, prefix: str, where: str) -> dict:
    """The VAE encoder up to mu (nets/vae.py Encoder) -> flat names."""
    out = {f"{prefix}/cls": _np(_get(enc, "cls", where=where)),
           f"{prefix}/pos": _np(_get(enc, "pos", where=where))}

    def put(name, d):
        for leaf, a in d.items():
            out[f"{prefix}/{name}/{leaf}"] = a

    def ln(tree, name):
        t = _get(tree, name, where=where)
        return {"scale": _np(_get(t, "scale", where=where)), "bias": _np(_get(t, "bias", where=where))}

    put("embed", _dense(enc, "Dense_0", where))
    put("head", _dense(enc, "Dense_1", where))
    put("mu", _dense(enc, "Dense_2", where))
    put("ln_out", ln(enc, "LayerNorm_0"))
    layers = sorted((k for k in enc if k.startswith("TransformerLayer_")), key=lambda k: int(k.split("_")[1]))
    for i, name in enumerate(layers):
        layer = enc[name]
        p = f"layer{i}"
        put(f"{p}/ln1", ln(layer, "LayerNorm_0"))
        put(f"{p}/ln2", ln(layer, "LayerNorm_1"))
        # TransformerLayer builds Dense(d_model) before Dense(ff_dim): Dense_1 is the first
        # feed-forward matrix, Dense_0 the second
        put(f"{p}/ff1", _dense(layer, "Dense_1", where))
        put(f"{p}/ff2", _dense(layer, "Dense_0", where))
        attn = _get(layer, "MultiHeadDotProductAttention_0", where=where)
        for part in ("query", "key", "value", "out"):
            put(f"{p}/attn/{part}", _dense(attn, part, where))
    return out


def encoder_config(enc, where) -> dict:
    q = _np(_get(enc, "TransformerLayer_0", "MultiHeadDotProductAttention_0", "query", "kernel",
                 where=where))
    ff = _np(_get(enc, "TransformerLayer_0", "Dense_1", "kernel", where=where))
    if ff.shape[0] != q.shape[0]:
        raise ExportError(f"{where}: feed-forward input {ff.shape} does not match d_model {q.shape[0]}")
    return {"d_model": int(q.shape[0]), "num_heads": int(q.shape[1]), "ff_dim": int(ff.shape[1]),
            "num_layers": sum(k.startswith("TransformerLayer_") for k in enc),
            "latent_dim": int(_np(_get(enc, "Dense_2", "bias", where=where)).shape[0]),
            "num_tokens": int(_np(enc["pos"]).shape[0])}


def stats_json(stats) -> dict:
    """A RunningStats (or its {count, mean, m2} dict) -> {count, mean, std} as the JAX
    normaliser computes std, in float32."""
    get = (lambda k: stats[k]) if isinstance(stats, dict) else (lambda k: getattr(stats, k))
    count, mean, m2 = _np(get("count")), _np(get("mean")), _np(get("m2"))
    std = np.sqrt(m2 / np.maximum(count, np.float32(1.0)) + np.float32(NORM_EPS)).astype(np.float32)
    if not (np.isfinite(mean).all() and np.isfinite(std).all()):
        raise ExportError("normaliser statistics are not finite")
    return {"count": float(count), "mean": [float(x) for x in mean], "std": [float(x) for x in std]}


def _index(tree, k):
    """Expert k of a K-stacked tree (dicts of arrays or RunningStats)."""
    if isinstance(tree, dict):
        return {key: _index(v, k) for key, v in tree.items()}
    if hasattr(tree, "m2"):
        return {"count": np.asarray(tree.count)[k], "mean": np.asarray(tree.mean)[k],
                "m2": np.asarray(tree.m2)[k]}
    return np.asarray(tree)[k]


# ---------------------------------------------------------------- assembling an export

def expert_part(actor_params, vae_params, norm, group: str, k: int, where: str):
    """(arrays, json entry, encoder config or None) of one expert."""
    arrays = mlp_arrays(_get(actor_params, "params", "MLP_0", where=where), f"expert{k}/actor", where)
    enc_cfg = None
    if vae_params is not None:
        enc = _get(vae_params, "params", "encoder", where=where)
        arrays.update(encoder_arrays(enc, f"expert{k}/encoder", where))
        enc_cfg = encoder_config(enc, where)
    entry = {"group": group, "use_vae": vae_params is not None,
             "norm": {"proprio": stats_json(norm["proprio"]), "ref": stats_json(norm["ref"])}}
    return arrays, entry, enc_cfg


def _hidden(arrays, prefix):
    n = sum(1 for k in arrays if k.startswith(prefix + "/dense") and k.endswith("/bias"))
    return [int(arrays[f"{prefix}/dense{i}/bias"].shape[0]) for i in range(n - 1)]


def build_export(experts: list[dict], *, gate: dict | None = None, alpha: float = 1.0,
                 profile=(0.002, 10), source: dict | None = None, termination: dict | None = None,
                 solver_iterations: int = 0, solver_ls_iterations: int = 0):
    """(arrays, meta) of an export. `experts`: dicts with actor, vae (or None), norm
    ({"proprio", "ref"}), group; `gate`: {"params": Gate params, "norm": {...}, "mode"};
    `termination`: the env's failure thresholds {"body_threshold", "shoulder_threshold"}
    (m), which the teleop loop applies to say when the robot failed; `solver_iterations`,
    `solver_ls_iterations`: the solver caps the policy was trained under (0: the scene's)."""
    from telegate_jax.envs import observations
    from telegate_jax.motion.library import FUTURE_OFFSETS, HISTORY_OFFSETS

    arrays, entries, enc_cfgs = {}, [], []
    for k, e in enumerate(experts):
        a, entry, enc_cfg = expert_part(e["actor"], e.get("vae"), e["norm"], e["group"], k, f"expert {k}")
        arrays.update(a)
        entries.append(entry)
        enc_cfgs.append(enc_cfg)
    if len({json.dumps(c, sort_keys=True) for c in enc_cfgs}) != 1:
        raise ExportError("experts have different encoder architectures")
    networks = {"actor_hidden": _hidden(arrays, "expert0/actor"), "encoder": enc_cfgs[0]}
    meta_gate = None
    if gate is not None:
        mode = gate.get("mode", "top1")
        if mode not in ("top1", "top2"):
            raise ExportError(f"gate mode {mode!r} cannot be deployed (it needs ground-truth labels); "
                              "export a top1 or top2 gate")
        arrays.update(mlp_arrays(_get(gate["params"], "params", "MLP_0", where="gate"), "gate", "gate"))
        k_out = arrays[f"gate/dense{len(_hidden(arrays, 'gate'))}/bias"].shape[0]
        if k_out != len(experts):
            raise ExportError(f"gate has {k_out} outputs for {len(experts)} experts")
        networks["gate_hidden"] = _hidden(arrays, "gate")
        meta_gate = {"num_experts": len(experts), "mode": mode,
                     "norm": {"proprio": stats_json(gate["norm"]["proprio"]),
                              "ref": stats_json(gate["norm"]["ref"])}}
    physics_dt, substeps = profile
    meta = {
        "format": deploy.FORMAT, "format_version": deploy.FORMAT_VERSION,
        "kind": "gate" if gate is not None else "expert",
        "source": {"exported_by": f"telegate_jax {__version__}", **(source or {})},
        "robot": {
            "joint_names": list(robot.JOINT_NAMES),
            "default_joint_pos": robot.DEFAULT_JOINT_POS.tolist(),
            "default_root_height": robot.DEFAULT_ROOT_HEIGHT,
            "joint_limits": robot.JOINT_LIMITS.tolist(),
            "kp": robot.KP.tolist(), "kd": robot.KD.tolist(),
            "torque_limits": robot.TORQUE_LIMITS.tolist(),
            "feet_bodies": [robot.BODY_NAMES[i] for i in robot.FEET],
            "tracked_bodies": [robot.BODY_NAMES[i] for i in robot.TRACKED_BODIES],
            "shoulder_bodies": [robot.BODY_NAMES[i] for i in robot.SHOULDERS],
        },
        "termination": {"body_threshold": 0.5, "shoulder_threshold": 0.3, **(termination or {}),
                        "rule": "failed when a tracked body is more than body_threshold (m) from its "
                                "reference, both relative to their pelvis in the pelvis frame, or a "
                                "shoulder's height is more than shoulder_threshold (m) off"},
        "control": {"dt": robot.CONTROL_DT, "physics_dt": physics_dt, "substeps": substeps,
                    "alpha": float(alpha),
                    **({"solver_iterations": int(solver_iterations)} if solver_iterations else {}),
                    **({"solver_ls_iterations": int(solver_ls_iterations)} if solver_ls_iterations else {}),
                    "lowpass_hz": LOWPASS_HZ,
                    "target": "clip(q_ref + alpha * action, joint_limits)",
                    "pd": "clip(kp (q_target - q) - kd qd, -torque_limits, torque_limits)"},
        "observation": {
            "proprio_dim": observations.PROPRIO_DIM, "ref_dim": observations.REF_DIM,
            "proprio_layout": {k: list(v) for k, v in observations.PROPRIO_LAYOUT.items()},
            "ref_layout": {k: list(v) for k, v in observations.REF_LAYOUT.items()},
            "history_offsets": list(HISTORY_OFFSETS), "future_offsets": list(FUTURE_OFFSETS),
            "fps": 50.0, "normalizer_clip": deploy.NORM_CLIP,
            "frames": "gravity, velocities in the pelvis/base frame; quaternions w x y z",
        },
        "experts": entries,
        "gate": meta_gate,
        "networks": networks,
        "expert_groups": [e["group"] for e in entries],
        "arrays": {k: list(v.shape) for k, v in sorted(arrays.items())},
    }
    return arrays, meta


def run_parts(cfg, params, normalizer):
    """(experts, gate) arguments of `build_export` from a loaded run's trees."""
    stage = cfg.get("stage", "expert")
    if stage in ("moe",) or (stage == "gate" and cfg.get("gate_mode", "top1") == "oracle"):
        raise ExportError(f"stage {stage!r} ({cfg.get('gate_mode', '')}) has no deployable export")
    if "experts" in params and "gate" in params:
        ex = params["experts"]
        k = int(np.asarray(_get(ex, "actor", "params", "MLP_0", "Dense_0", "bias", where="experts")).shape[0])
        groups = _gate_groups(cfg, k)
        experts = [{"actor": _index(ex["actor"], i), "vae": _index(ex["vae"], i) if "vae" in ex else None,
                    "norm": _index(ex["norm"], i), "group": groups[i]} for i in range(k)]
        gate = {"params": params["gate"], "norm": normalizer, "mode": cfg.get("gate_mode", "top1")}
        return experts, gate
    if "actor" in params:
        group = str(cfg.get("groups", "expert"))
        return [{"actor": params["actor"], "vae": params.get("vae") if cfg.get("use_vae", True) else None,
                 "norm": normalizer, "group": group}], None
    raise ExportError(f"stage {stage!r}: parameters have neither an actor nor a gate")


def _gate_groups(cfg, k) -> list[str]:
    groups = [g for g in str(cfg.get("expert_groups", "")).split(",") if g]
    if len(groups) == k:
        return groups
    found = []
    for d in [x.strip() for x in str(cfg.get("experts", "")).split(",") if x.strip()]:
        path = Path(d) / "config.json"
        if path.is_file():
            found.append(str(json.loads(path.read_text()).get("groups", "")).split(",")[0])
    return found if len(found) == k else [f"expert{i}" for i in range(k)]


# ---------------------------------------------------------------- writing

def _check_out(out: Path, force: bool):
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ExportError(f"{out}: not empty; pass --force to overwrite")


def write_export(out, arrays: dict, meta: dict, *, force=False) -> Path:
    """Write policy.npz + policy.json into `out` (each via a temporary file + rename)."""
    out = Path(out)
    _check_out(out, force)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, **{k: np.ascontiguousarray(v, np.float32) for k, v in arrays.items()})
    for name, payload in ((deploy.NPZ_NAME, buf.getvalue()),
                          (deploy.JSON_NAME, (json.dumps(meta, indent=1) + "\n").encode())):
        tmp = out / f".{name}.tmp"
        tmp.write_bytes(payload)
        os.replace(tmp, out / name)
    return out


def export_run(run_dir, out, *, step=None, force=False) -> Path:
    """Load a run's checkpoint and write its deployable export into `out`."""
    from telegate_jax.envs.tracking import PROFILES
    from telegate_jax.stages.runs import load_run

    _check_out(Path(out), force)  # fail before the (slow) checkpoint load
    run = load_run(run_dir, step)
    experts, gate = run_parts(run.cfg, run.params, run.normalizer)
    source = {"run": Path(run_dir).resolve().name, "step": run.step, "stage": run.cfg.get("stage", "expert")}
    env = run.cfg.env
    termination = {"body_threshold": float(env.get("body_threshold", 0.5)),
                   "shoulder_threshold": float(env.get("shoulder_threshold", 0.3))}
    arrays, meta = build_export(experts, gate=gate, alpha=float(env.alpha),
                                profile=PROFILES[env.get("profile", "default")], source=source,
                                termination=termination,
                                solver_iterations=int(env.get("solver_iterations", 0)),
                                solver_ls_iterations=int(env.get("solver_ls_iterations", 0)))
    return write_export(out, arrays, meta, force=force)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m telegate_jax.export", description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True, help="training run folder (config.json + checkpoints/)")
    ap.add_argument("--out", required=True, help="output folder for policy.npz + policy.json")
    ap.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")
    ap.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    args = ap.parse_args(argv)
    try:
        out = export_run(args.run, args.out, step=args.step, force=args.force)
    except (ExportError, FileNotFoundError, ValueError, RuntimeError) as exc:
        print(f"export: error: {exc}", file=sys.stderr)
        return 2
    meta = json.loads((out / deploy.JSON_NAME).read_text())
    size = (out / deploy.NPZ_NAME).stat().st_size / 1e6
    print(f"wrote {out}/{deploy.NPZ_NAME} ({size:.1f} MB, {len(meta['arrays'])} arrays) and "
          f"{deploy.JSON_NAME}: {meta['kind']}, experts {meta['expert_groups']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
