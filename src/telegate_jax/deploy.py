"""Run an exported TeleGate policy with numpy alone (no jax, no flax).

    policy = load_policy("policy/")                   # policy.npz + policy.json
    o = proprioception(qpos, qvel, prev_target)       # (96,)
    ring.push(reference_frame(...)); hist = ring.window()   # (5, 70), m_t = hist[-1]
    action, expert = policy.act(o, hist[-1], hist)    # residual (29,), expert index
    q_target = policy.target(action, q_ref)           # q_ref + alpha a, clamped

    python -m telegate_jax.deploy --policy DIR --check    # validate, summarise, time one step

A robot computer needs only this module, `telegate_jax.robot` (plain tables) and the
export folder. What it computes is exactly the training code's deterministic action
(`ExpertAgent.deterministic`, or the gate's argmax expert), written out layer by layer:

- normalisation: clip((x - mean) / std, -10, 10) with each network's own statistics
  (an expert's for its actor and encoder, the gate run's for the gate);
- VAE encoder, mean only (deployment uses z = mu): Dense 70->256 per history frame, a
  learned CLS token in front, learned position embeddings, 3 pre-LN Transformer layers
  (LayerNorm eps 1e-6; 8-head attention with 1/sqrt(head_dim) scaling; feed-forward
  256->512->256 with the tanh form of GELU, flax's default), LayerNorm on the CLS output,
  Dense + ReLU, Dense -> mu (32). log sigma and the decoder are not exported;
- actor: MLP (512, 512, 256, 256, 128) with ReLU on (o, m, z), then tanh: the action in
  [-1, 1], which the PD target scales by alpha once;
- gate: the same MLP on (o, m) -> K logits; only the argmax expert is evaluated, which
  keeps a 4-expert step inside the 2 ms budget (bench/deploy.md). A "top2" gate (a
  Table-3 baseline) mixes the two best experts with softmax weights over their logits.

Everything runs in float32 like the JAX code, so the two agree to ~1e-6.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT = "telegate-policy"
FORMAT_VERSION = 1
NPZ_NAME = "policy.npz"
JSON_NAME = "policy.json"
NORM_CLIP = 10.0
LN_EPS = 1e-6
GRAVITY_W = np.array([0.0, 0.0, -1.0])


class PolicyFormatError(ValueError):
    """An export folder that cannot be used; the message names the file."""

    def __init__(self, path, message):
        super().__init__(f"{path}: {message}")
        self.path = Path(path)


def limit_blas_threads(n: int = 1) -> bool:
    """Cap OpenBLAS's threads for this process; True if it took effect.

    The networks multiply a handful of rows by a matrix; OpenBLAS spreads such products
    over all cores, and on a busy 2-core machine waiting for the other core turns a 2 ms
    step into 30-100 ms (measured: bench/deploy.md). One thread is the fastest and the
    steadiest. Works on numpy's bundled OpenBLAS (found through /proc/self/maps, Linux);
    elsewhere set OPENBLAS_NUM_THREADS=1 before starting Python."""
    import ctypes

    try:
        with open("/proc/self/maps") as f:
            libs = {line.split()[-1] for line in f if "openblas" in line.lower() and "/" in line}
    except OSError:
        return False
    names = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
             "openblas_set_num_threads64_", "openblas_set_num_threads")
    done = False
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in names:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(ctypes.c_int(n))
                done = True
                break
    return done


# ---------------------------------------------------------------- quaternions (w x y z)

def quat_rotate_inv(q, v):
    """World vectors v (..., 3) expressed in the frame of unit quaternions q: R(q)^T v."""
    q = np.asarray(q)
    w, u = q[..., :1], -q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def body_pos_local(body_pos, body_quat):
    """Body positions relative to the pelvis (body 0), in the pelvis frame: the numpy twin
    of `envs.frames.body_pos_local` (tested equal)."""
    body_pos, body_quat = np.asarray(body_pos), np.asarray(body_quat)
    return quat_rotate_inv(np.broadcast_to(body_quat[0], body_pos.shape[:-1] + (4,)), body_pos - body_pos[0])


def projected_gravity(q):
    return quat_rotate_inv(q, np.broadcast_to(GRAVITY_W, np.shape(q)[:-1] + (3,)))


# ---------------------------------------------------------------- observations

def proprioception(qpos, qvel, prev_target) -> np.ndarray:
    """o_t (96): gravity and base linear velocity in the base frame, gyro, joint positions
    and velocities, previous motor target (envs/observations.py `proprioception`).
    MuJoCo's free joint holds the linear velocity in the world frame and the angular one
    in the body frame."""
    q = qpos[3:7]
    return np.concatenate([projected_gravity(q), quat_rotate_inv(q, qvel[0:3]), qvel[3:6],
                           qpos[7:], qvel[6:], prev_target]).astype(np.float32)


def reference_frame(root_quat, root_lin_vel_w, root_ang_vel_w, joint_pos, joint_vel,
                    root_height, feet_height) -> np.ndarray:
    """m_t (70) from a reference pose and its velocities (world frame), as
    envs/observations.py `reference_frames` builds it from the motion library."""
    q = np.asarray(root_quat, np.float64)
    return np.concatenate([projected_gravity(q), quat_rotate_inv(q, root_lin_vel_w),
                           quat_rotate_inv(q, root_ang_vel_w), joint_pos, joint_vel,
                           np.atleast_1d(root_height), feet_height]).astype(np.float32)


class HistoryRing:
    """The last reference frames; `window()` gives M_t^- at `offsets` (e.g. -20, -10, -5,
    -1, 0), clamped to the first frame pushed, as the library clamps at a clip start."""

    def __init__(self, offsets=(-20, -10, -5, -1, 0), dim=70):
        self.offsets = tuple(int(o) for o in offsets)
        if max(self.offsets) != 0 or min(self.offsets) > 0:
            raise ValueError(f"history offsets {self.offsets} must end at 0 and look back")
        self.size = 1 - min(self.offsets)
        self.buf = np.zeros((self.size, dim), np.float32)
        self.count = 0

    def reset(self):
        self.count = 0

    def push(self, m):
        self.buf[self.count % self.size] = m
        self.count += 1

    def window(self) -> np.ndarray:
        if self.count == 0:
            raise RuntimeError("history ring is empty: push a reference frame first")
        t = self.count - 1
        idx = [max(t + o, 0) % self.size for o in self.offsets]
        return self.buf[idx]


# ---------------------------------------------------------------- layers

def normalize(x, mean, std):
    return np.clip((x - mean) / std, -NORM_CLIP, NORM_CLIP)


def layer_norm(x, scale, bias):
    mu = x.mean(-1, keepdims=True)
    var = np.maximum((x * x).mean(-1, keepdims=True) - mu * mu, 0.0)  # flax's fast variance
    return (x - mu) / np.sqrt(var + LN_EPS) * scale + bias


def gelu(x):
    """flax.linen.gelu's default (approximate=True): the tanh form."""
    c = np.float32(np.sqrt(2.0 / np.pi))
    return 0.5 * x * (1.0 + np.tanh(c * (x + np.float32(0.044715) * (x * x * x))))  # x**3: slow pow


def mlp(x, layers):
    """ReLU between the (kernel, bias) layers, none after the last."""
    for w, b in layers[:-1]:
        x = np.maximum(x @ w + b, 0.0)
    w, b = layers[-1]
    return x @ w + b


@dataclass
class AttentionLayer:
    """One pre-LN Transformer layer (nets/vae.py TransformerLayer) on (tokens, d_model)."""

    ln1: tuple
    wq: tuple           # (kernel (d, d), bias (d,)), heads-major columns
    wk: tuple
    wv: tuple
    wo: np.ndarray      # (d, d)
    bo: np.ndarray
    ln2: tuple
    ff1: tuple
    ff2: tuple
    heads: int

    def __call__(self, x, cls_only=False):
        """x (tokens, d) -> (tokens, d); `cls_only`: just the first token's output (1, d),
        all the encoder's last layer needs (the other tokens still serve as keys/values)."""
        n, d = x.shape
        hd = d // self.heads
        h = layer_norm(x, *self.ln1)
        # three (d, d) products, not one (d, 3d): OpenBLAS's small-matrix path is ~2x faster
        heads = lambda t, wb: (t @ wb[0] + wb[1]).reshape(len(t), self.heads, hd).transpose(1, 0, 2)
        if cls_only:
            x = x[:1]
        q, k, v = heads(h[:len(x)], self.wq), heads(h, self.wk), heads(h, self.wv)  # (heads, n, hd)
        logits = (q / np.float32(np.sqrt(hd))) @ k.transpose(0, 2, 1)
        logits = np.exp(logits - logits.max(-1, keepdims=True))
        att = logits / logits.sum(-1, keepdims=True)
        o = (att @ v).transpose(1, 0, 2).reshape(len(x), d)
        x = x + o @ self.wo + self.bo
        h = layer_norm(x, *self.ln2)
        h = gelu(h @ self.ff1[0] + self.ff1[1]) @ self.ff2[0] + self.ff2[1]
        return x + h


@dataclass
class Encoder:
    """The VAE encoder's mean: normalised history (5, 70) -> mu (32)."""

    embed: tuple
    cls: np.ndarray
    pos: np.ndarray
    layers: list
    ln_out: tuple
    head: tuple
    mu: tuple

    def __call__(self, history):
        x = np.concatenate([self.cls[None], history @ self.embed[0] + self.embed[1]], 0) + self.pos
        for layer in self.layers[:-1]:
            x = layer(x)
        h = layer_norm(self.layers[-1](x, cls_only=True)[0], *self.ln_out)
        h = np.maximum(h @ self.head[0] + self.head[1], 0.0)
        return h @ self.mu[0] + self.mu[1]


@dataclass
class Stats:
    mean: np.ndarray
    std: np.ndarray

    def __call__(self, x):
        return normalize(x, self.mean, self.std)


@dataclass
class Expert:
    group: str
    actor: list
    encoder: Encoder | None
    proprio: Stats
    ref: Stats

    def __call__(self, o, m, history):
        p, r = self.proprio(o), self.ref(m)
        if self.encoder is None:
            z = np.zeros(0, np.float32)
        else:
            z = self.encoder(self.ref(history))
        x = np.concatenate([p, r, z])
        return np.tanh(mlp(x, self.actor)).astype(np.float32)  # alpha: Policy.target's


@dataclass
class GateNet:
    layers: list
    proprio: Stats
    ref: Stats
    mode: str = "top1"   # "top2": softmax over the two best logits mixes their actions

    def logits(self, o, m):
        return mlp(np.concatenate([self.proprio(o), self.ref(m)]), self.layers)


class Policy:
    """A loaded export: `act(o, m, history)` -> (residual action, expert index)."""

    def __init__(self, meta: dict, experts: list, gate: GateNet | None):
        self.meta = meta
        self.experts = experts
        self.gate = gate
        self.alpha = float(meta["control"]["alpha"])
        lim = np.asarray(meta["robot"]["joint_limits"], np.float64)
        self.q_lo, self.q_hi = lim[:, 0], lim[:, 1]
        self.groups = tuple(e.group for e in experts)
        self.history_offsets = tuple(meta["observation"]["history_offsets"])

    @property
    def num_experts(self) -> int:
        return len(self.experts)

    def choose(self, o, m) -> int:
        if self.gate is None:
            return 0
        return int(np.argmax(self.gate.logits(np.asarray(o, np.float32), np.asarray(m, np.float32))))

    def act(self, o, m, history):
        """Deterministic residual action of the chosen expert for one observation."""
        o = np.asarray(o, np.float32)
        m = np.asarray(m, np.float32)
        history = np.asarray(history, np.float32)
        if self.gate is not None and self.gate.mode == "top2":
            logits = self.gate.logits(o, m)
            second, first = np.argsort(logits)[-2:]
            w = np.exp(logits[[first, second]] - logits[first])
            w = w / w.sum()
            a = w[0] * self.experts[first](o, m, history) + w[1] * self.experts[second](o, m, history)
            return a.astype(np.float32), int(first)
        k = self.choose(o, m)
        return self.experts[k](o, m, history), k

    def target(self, action, ref_joint_pos):
        """PD target q_ref + alpha a clamped to the joint limits (TrackingEnv.step)."""
        return np.clip(ref_joint_pos + self.alpha * action, self.q_lo, self.q_hi)


# ---------------------------------------------------------------- loading

def _read_json(path: Path) -> dict:
    if not path.is_file():
        raise PolicyFormatError(path, "missing (export a run with python -m telegate_jax.export)")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PolicyFormatError(path, f"not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise PolicyFormatError(path, f"not a {FORMAT} file (format={meta.get('format')!r})"
                                if isinstance(meta, dict) else "not a JSON object")
    if meta.get("format_version") != FORMAT_VERSION:
        raise PolicyFormatError(path, f"format_version {meta.get('format_version')!r} is not the "
                                      f"supported {FORMAT_VERSION}; re-export with this version")
    for key in ("kind", "robot", "control", "observation", "experts", "networks"):
        if key not in meta:
            raise PolicyFormatError(path, f"missing field {key!r}")
    return meta


def _read_npz(path: Path) -> dict:
    if not path.is_file():
        raise PolicyFormatError(path, "missing (export a run with python -m telegate_jax.export)")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise PolicyFormatError(path, f"unreadable npz ({type(exc).__name__}: {exc})") from None


class _Arrays:
    """Name lookup that reports missing or misshapen arrays against the npz file."""

    def __init__(self, path, arrays):
        self.path, self.arrays = path, arrays

    def __call__(self, name, shape=None):
        if name not in self.arrays:
            raise PolicyFormatError(self.path, f"missing array {name!r}")
        a = self.arrays[name]
        if a.dtype != np.float32:
            raise PolicyFormatError(self.path, f"array {name!r} is {a.dtype}, expected float32")
        if shape is not None and a.shape != tuple(shape):
            raise PolicyFormatError(self.path, f"array {name!r} has shape {a.shape}, expected {shape}")
        if not np.isfinite(a).all():
            raise PolicyFormatError(self.path, f"array {name!r} has non-finite values")
        return a

    def dense(self, prefix):
        return self(prefix + "/kernel"), self(prefix + "/bias")


def _stats(path, entry, dim) -> Stats:
    try:
        mean = np.asarray(entry["mean"], np.float32)
        std = np.asarray(entry["std"], np.float32)
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyFormatError(path, f"bad normaliser entry ({exc})") from None
    if mean.shape != (dim,) or std.shape != (dim,) or not (std > 0).all():
        raise PolicyFormatError(path, f"normaliser needs {dim} means and positive stds")
    return Stats(mean, std)


def _encoder(a: _Arrays, prefix: str, cfg: dict) -> Encoder:
    d, heads = int(cfg["d_model"]), int(cfg["num_heads"])
    layers = []
    for i in range(int(cfg["num_layers"])):
        p = f"{prefix}/layer{i}"
        qkv = [(a(f"{p}/attn/{n}/kernel", (d, heads, d // heads)).reshape(d, d),
                a(f"{p}/attn/{n}/bias", (heads, d // heads)).reshape(d)) for n in ("query", "key", "value")]
        layers.append(AttentionLayer(
            ln1=(a(f"{p}/ln1/scale"), a(f"{p}/ln1/bias")), wq=qkv[0], wk=qkv[1], wv=qkv[2],
            wo=a(f"{p}/attn/out/kernel", (heads, d // heads, d)).reshape(d, d), bo=a(f"{p}/attn/out/bias"),
            ln2=(a(f"{p}/ln2/scale"), a(f"{p}/ln2/bias")),
            ff1=a.dense(f"{p}/ff1"), ff2=a.dense(f"{p}/ff2"), heads=heads))
    return Encoder(embed=a.dense(f"{prefix}/embed"), cls=a(f"{prefix}/cls", (d,)), pos=a(f"{prefix}/pos"),
                   layers=layers, ln_out=(a(f"{prefix}/ln_out/scale"), a(f"{prefix}/ln_out/bias")),
                   head=a.dense(f"{prefix}/head"), mu=a.dense(f"{prefix}/mu"))


def _mlp_layers(a: _Arrays, prefix: str, depth: int) -> list:
    return [a.dense(f"{prefix}/dense{i}") for i in range(depth)]


def load_policy(folder) -> Policy:
    """Load `folder/policy.json` and `folder/policy.npz` (as written by telegate_jax.export)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise PolicyFormatError(folder, "not a folder (expected policy.json + policy.npz inside)")
    json_path, npz_path = folder / JSON_NAME, folder / NPZ_NAME
    meta = _read_json(json_path)
    a = _Arrays(npz_path, _read_npz(npz_path))
    obs = meta["observation"]
    pdim, rdim = int(obs["proprio_dim"]), int(obs["ref_dim"])
    net = meta["networks"]
    depth = len(net["actor_hidden"]) + 1
    experts = []
    for k, entry in enumerate(meta["experts"]):
        try:
            enc = _encoder(a, f"expert{k}/encoder", net["encoder"]) if entry["use_vae"] else None
            experts.append(Expert(group=str(entry["group"]), actor=_mlp_layers(a, f"expert{k}/actor", depth),
                                  encoder=enc, proprio=_stats(json_path, entry["norm"]["proprio"], pdim),
                                  ref=_stats(json_path, entry["norm"]["ref"], rdim)))
        except (KeyError, TypeError) as exc:
            raise PolicyFormatError(json_path, f"experts[{k}]: missing field {exc}") from None
    if not experts:
        raise PolicyFormatError(json_path, "no experts")
    gate = None
    if meta["kind"] == "gate":
        g = meta.get("gate") or {}
        try:
            gate = GateNet(_mlp_layers(a, "gate", len(net["gate_hidden"]) + 1),
                           _stats(json_path, g["norm"]["proprio"], pdim),
                           _stats(json_path, g["norm"]["ref"], rdim), mode=str(g.get("mode", "top1")))
        except (KeyError, TypeError) as exc:
            raise PolicyFormatError(json_path, f"gate: missing field {exc}") from None
        if gate.mode not in ("top1", "top2"):
            raise PolicyFormatError(json_path, f"gate mode {gate.mode!r}: expected top1 or top2")
        if gate.layers[-1][1].shape != (len(experts),):
            raise PolicyFormatError(npz_path, f"gate has {gate.layers[-1][1].shape[0]} outputs for "
                                              f"{len(experts)} experts")
    elif meta["kind"] != "expert":
        raise PolicyFormatError(json_path, f"kind {meta['kind']!r}: expected 'expert' or 'gate'")
    _check_shapes(npz_path, experts, pdim, rdim)
    return Policy(meta, experts, gate)


def _check_shapes(path, experts, pdim, rdim):
    for k, e in enumerate(experts):
        zdim = 0 if e.encoder is None else e.encoder.mu[1].shape[0]
        if e.actor[0][0].shape[0] != pdim + rdim + zdim:
            raise PolicyFormatError(path, f"expert{k}/actor/dense0 takes {e.actor[0][0].shape[0]} inputs, "
                                          f"expected {pdim + rdim + zdim}")
        if e.encoder is not None and e.encoder.embed[0].shape[0] != rdim:
            raise PolicyFormatError(path, f"expert{k}/encoder/embed takes {e.encoder.embed[0].shape[0]} "
                                          f"inputs, expected {rdim}")


# ---------------------------------------------------------------- CLI

def summary(policy: Policy) -> str:
    meta = policy.meta
    ctrl, src = meta["control"], meta.get("source", {})
    gate = "" if policy.gate is None else f", gate {policy.gate.mode}"
    return (f"{meta['kind']} policy, experts {list(policy.groups)}{gate}; exported from "
            f"{src.get('run', '?')} step {src.get('step', '?')} by {src.get('exported_by', '?')}; "
            f"control {1 / float(ctrl['dt']):g} Hz, physics {ctrl['physics_dt']} s x {ctrl['substeps']}, "
            f"alpha {ctrl['alpha']}")


def step_latency(policy: Policy, repeats: int = 200) -> dict:
    """Seconds per `act` on a standing observation (p50, p99, max), after a warm-up."""
    import time

    dim = int(policy.meta["observation"]["ref_dim"])
    ring = HistoryRing(policy.history_offsets, dim)
    ring.push(np.zeros(dim, np.float32))
    o = np.zeros(int(policy.meta["observation"]["proprio_dim"]), np.float32)
    window = ring.window()
    times = []
    for i in range(repeats + 20):
        t0 = time.perf_counter()
        policy.act(o, window[-1], window)
        if i >= 20:
            times.append(time.perf_counter() - t0)
    t = np.asarray(times)
    return {"p50": float(np.percentile(t, 50)), "p99": float(np.percentile(t, 99)), "max": float(t.max())}


def main(argv=None) -> int:
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m telegate_jax.deploy",
                                 description="Check an exported policy with numpy alone: load and "
                                             "validate it, print its summary and one step's latency.")
    ap.add_argument("--policy", required=True, help="export folder (policy.json + policy.npz)")
    ap.add_argument("--check", action="store_true", help="validate and time (the only action; default)")
    ap.add_argument("--repeats", type=int, default=200, help="steps timed")
    args = ap.parse_args(argv)
    limit_blas_threads(1)
    try:
        policy = load_policy(args.policy)
    except PolicyFormatError as exc:
        print(f"deploy: error: {exc}", file=sys.stderr)
        return 2
    print(summary(policy))
    lat = step_latency(policy, max(args.repeats, 1))
    print(f"one step (observation -> action): p50 {lat['p50'] * 1e3:.2f} ms, p99 {lat['p99'] * 1e3:.2f} ms, "
          f"max {lat['max'] * 1e3:.2f} ms over {max(args.repeats, 1)} steps")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
