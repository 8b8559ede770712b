"""Orbax checkpoints that resume a run exactly.

A checkpoint holds the whole `TrainState`: parameters, optimiser state, observation
normaliser, curriculum, every env's state, the per-env policy keys, the trainer key and
the update counter. The env states' MJX `Data` is stored compactly (qpos, qvel, solver
warm start, time): `mjx.step` recomputes every other field from those before reading
it, so a restored run continues bit for bit.

Checkpoints live in `RUN/checkpoints/<update>/`; only finite states are ever saved, so a
run that diverges keeps its last good checkpoint.

A portable checkpoint (`save_portable`, `RUN/portable/`) is the slim part that moves a
run to another machine: everything but the env states (which are most of a 32768-env
checkpoint), in npz shards of at most 15 MiB. `train --init_from DIR` continues from it
with fresh envs.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import shutil
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import struct

from telegate_jax.ppo.train import TrainState


@struct.dataclass
class CompactData:
    qpos: jax.Array
    qvel: jax.Array
    qacc_warmstart: jax.Array
    time: jax.Array


def compact(ts: TrainState) -> TrainState:
    d = ts.env_state.data
    return ts.replace(env_state=ts.env_state.replace(
        data=CompactData(d.qpos, d.qvel, d.qacc_warmstart, d.time)))


def expand(ts: TrainState, batched_data) -> TrainState:
    """Put compact env data back into batched MJX data of the same batch: the fresh envs'
    own (reset) data, whose other fields `mjx.step` recomputes. Not a broadcast of the
    unbatched template: eagerly, that compiles one small program per Data field, seconds
    of every resume on a GPU."""
    c = ts.env_state.data
    full = batched_data.replace(qpos=c.qpos, qvel=c.qvel, qacc_warmstart=c.qacc_warmstart, time=c.time)
    return ts.replace(env_state=ts.env_state.replace(data=full))


class CheckpointError(ValueError):
    """No checkpoint of a run can be restored: the message names what was tried."""


SUMS = "sums"   # RUN/checkpoints.sums/<step>.json: size and sha256 of every file of a step


def _file_sums(step_dir: Path) -> dict:
    out = {}
    for f in sorted(p for p in step_dir.rglob("*") if p.is_file()):
        h = hashlib.sha256()
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        out[str(f.relative_to(step_dir))] = [f.stat().st_size, h.hexdigest()]
    return out


def damage(step_dir: Path, sums_file: Path) -> str | None:
    """What is wrong with a checkpoint folder against the sums written when it was saved
    (None: intact, or saved without sums). Checked before orbax reads anything: a damaged
    file makes orbax's asynchronous reads fail with dozens of tracebacks."""
    if not sums_file.is_file():
        return None
    try:
        want = json.loads(sums_file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return f"{sums_file} unreadable"
    for name, (size, _) in want.items():
        f = step_dir / name
        if not f.is_file():
            return f"{name} missing"
        if f.stat().st_size != size:
            return f"{name} has {f.stat().st_size} bytes, {size} were saved"
    have = _file_sums(step_dir)
    for name, (_, digest) in want.items():
        if have[name][1] != digest:
            return f"{name} changed since it was saved (sha256)"
    return None


class Checkpointer:
    def __init__(self, run_dir, max_to_keep: int = 3, warn=None):
        self.directory = Path(run_dir).resolve() / "checkpoints"
        self.sums_dir = self.directory.with_name("checkpoints." + SUMS)
        self.manager = ocp.CheckpointManager(
            self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True))
        self.warn = warn or (lambda line: print(line, file=sys.stderr, flush=True))

    def latest(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, ts: TrainState) -> None:
        self.manager.save(step, args=ocp.args.StandardSave(compact(ts)), force=True)
        self.manager.wait_until_finished()
        self.sums_dir.mkdir(exist_ok=True)
        tmp = self.sums_dir / f".{step}.json.tmp"
        tmp.write_text(json.dumps(_file_sums(self.directory / str(step))))
        tmp.replace(self.sums_dir / f"{step}.json")
        kept = {str(s) for s in self.manager.all_steps()}
        for f in self.sums_dir.glob("*.json"):
            if f.stem not in kept:
                f.unlink()

    def restore(self, ts_like: TrainState, step: int | None = None) -> TrainState:
        """Restore into the shapes, dtypes and shardings of `ts_like` (a fresh state of the
        run: its env data fills the fields a checkpoint leaves out): checkpoint `step`, or
        the newest intact one (a damaged newer one is named, then skipped)."""
        steps = sorted(self.manager.all_steps(), reverse=True) if step is None else [step]
        if not steps:
            raise FileNotFoundError(f"{self.directory}: no checkpoint to resume from")
        abstract = jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None)),
            compact(ts_like))
        tried = []
        for s in steps:
            where = self.directory / str(s)
            why = damage(where, self.sums_dir / f"{s}.json")
            if why is None:
                try:
                    restored = self.manager.restore(s, args=ocp.args.StandardRestore(abstract))
                except Exception as exc:  # orbax raises many types for a damaged checkpoint
                    why = f"cannot restore ({type(exc).__name__}: {str(exc).splitlines()[0][:200]})"
                else:
                    if tried:
                        self.warn(f"resuming from {where}, the newest intact checkpoint")
                    return expand(restored, ts_like.env_state.data)
            tried.append(s)
            self.warn(f"{where}: damaged checkpoint: {why}"
                      + ("; trying the previous one" if s != steps[-1] else ""))
        raise CheckpointError(f"{self.directory}: no intact checkpoint to resume from "
                              f"(tried {', '.join(map(str, tried))})")

    def close(self):
        self.manager.close()


def load_tree(run_dir, step: int | None = None):
    """(step, raw tree) of a run's checkpoint without building its env: nested dicts of
    numpy arrays, keyed like `TrainState` (params, normalizer, ...). For evaluation and
    export, which need the policy but not the 32768 env states' shapes."""
    directory = Path(run_dir).resolve() / "checkpoints"
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory}: no checkpoints (is {run_dir} a training run?)")
    manager = ocp.CheckpointManager(directory)
    try:
        step = manager.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"{directory}: holds no checkpoint")
        why = damage(directory / str(step), directory.with_name("checkpoints." + SUMS) / f"{step}.json")
        if why is not None:
            raise CheckpointError(f"{directory / str(step)}: damaged checkpoint: {why}")
        try:
            tree = manager.restore(step, args=ocp.args.StandardRestore())
        except Exception as exc:  # orbax raises many types for a damaged checkpoint
            raise CheckpointError(f"{directory / str(step)}: cannot read checkpoint "
                                  f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]})") from None
    finally:
        manager.close()
    return step, tree


# ---------------------------------------------------------------- portable continuation

PORTABLE_VERSION = 1
PORTABLE_FIELDS = ("params", "opt_state", "normalizer", "curriculum", "key", "update")
PORTABLE_SHARD_BYTES = 15 * 2**20
_SHARD_ARRAY_BYTES = PORTABLE_SHARD_BYTES - 2**18   # room for the npz's own headers
PORTABLE_MANIFEST = "manifest.json"
# the saving run's metrics, for the continued run's curve; gzip keeps a long run's
# thousands of rows a small part of the checkpoint's size
PORTABLE_HISTORY = "metrics.csv.gz"
# leaves added after version 1 was first written: a checkpoint without them continues with
# their fresh value (the start bins' hazards start again from zero)
PORTABLE_OPTIONAL = frozenset({"['curriculum'].bin_hazard"})


class PortableCheckpointError(ValueError):
    """A portable checkpoint that cannot be read or does not fit the run: the message
    names the file and the field."""


def _portable_leaves(ts: TrainState):
    tree = {f: getattr(ts, f) for f in PORTABLE_FIELDS}
    flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
    return [jax.tree_util.keystr(path) for path, _ in flat], [x for _, x in flat], treedef


def save_portable(directory, ts: TrainState, meta: dict | None = None,
                  history: Path | None = None) -> list[Path]:
    """Write what continues a run on another machine -- parameters, optimiser state,
    observation normaliser, curriculum, trainer key and update counter; no env state --
    as uncompressed npz shards of at most 15 MiB each plus `manifest.json` (names,
    shapes, dtypes, `meta`). `history`: the run's metrics.csv, copied in beside them
    (PORTABLE_HISTORY) so that the continued run's learning curve starts at update 1.
    Replaces `directory` atomically; returns the files."""
    directory = Path(directory)
    names, leaves, _ = _portable_leaves(ts)
    arrays = [np.asarray(x) for x in jax.device_get(leaves)]
    shards, sizes = [[]], [0]
    for i, a in enumerate(arrays):
        if a.nbytes > _SHARD_ARRAY_BYTES:
            raise PortableCheckpointError(f"{names[i]}: {a.nbytes} bytes, more than one shard holds")
        if sizes[-1] + a.nbytes > _SHARD_ARRAY_BYTES:
            shards.append([])
            sizes.append(0)
        shards[-1].append(i)
        sizes[-1] += a.nbytes
    tmp = directory.with_name(directory.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    entries = [None] * len(arrays)
    for s, members in enumerate(shards):
        fname = f"part-{s:03d}.npz"
        np.savez(tmp / fname, **{f"a{i}": arrays[i] for i in members})
        for i in members:
            entries[i] = {"name": names[i], "file": fname, "key": f"a{i}",
                          "shape": list(arrays[i].shape), "dtype": str(arrays[i].dtype)}
    manifest = {"format": "telegate-jax portable checkpoint", "version": PORTABLE_VERSION,
                "leaves": entries, "meta": meta or {}}
    (tmp / PORTABLE_MANIFEST).write_text(json.dumps(manifest, indent=1))
    if history is not None and Path(history).is_file():
        with open(history, "rb") as src, open(tmp / PORTABLE_HISTORY, "wb") as raw, \
                gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as dst:
            shutil.copyfileobj(src, dst)
    old = directory.with_name(directory.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if directory.exists():
        directory.rename(old)
    tmp.rename(directory)
    shutil.rmtree(old, ignore_errors=True)
    return sorted(directory.iterdir())


def copy_portable_history(directory, dest) -> bool:
    """Write the metrics.csv a portable checkpoint carries to `dest`; False when it
    carries none (written before it did, or by `save_portable` without `history`)."""
    path = Path(directory) / PORTABLE_HISTORY
    if not path.is_file():
        return False
    try:
        with gzip.open(path, "rb") as src, open(dest, "wb") as dst:
            shutil.copyfileobj(src, dst)
    except (OSError, EOFError) as exc:
        raise PortableCheckpointError(f"{path}: cannot read ({exc})") from None
    return True


def read_portable_manifest(directory) -> dict:
    path = Path(directory) / PORTABLE_MANIFEST
    if not path.is_file():
        raise PortableCheckpointError(f"{path}: missing (is {directory} a portable checkpoint?)")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PortableCheckpointError(f"{path}: not a portable checkpoint manifest ({exc})") from None
    if manifest.get("version") != PORTABLE_VERSION or "leaves" not in manifest:
        raise PortableCheckpointError(f"{path}: version {manifest.get('version')!r}, this package reads "
                                      f"{PORTABLE_VERSION}")
    return manifest


def load_portable(directory, ts_like: TrainState) -> tuple[TrainState, dict]:
    """(ts_like with the portable fields replaced from `directory`, its meta). Every leaf
    must match `ts_like`'s name, shape and dtype (a run of the same config); values are
    restored bit for bit, with `ts_like`'s shardings."""
    directory = Path(directory)
    manifest = read_portable_manifest(directory)
    names, leaves, treedef = _portable_leaves(ts_like)
    entries = {e["name"]: e for e in manifest["leaves"]}
    missing, extra = sorted(set(names) - set(entries)), sorted(set(entries) - set(names))
    if extra or set(missing) - PORTABLE_OPTIONAL:
        raise PortableCheckpointError(
            f"{directory / PORTABLE_MANIFEST}: does not fit this config (missing {missing[:3]}, "
            f"unexpected {extra[:3]})")
    opened = {}
    out = []
    try:
        for name, like in zip(names, leaves, strict=True):
            if name not in entries:   # an optional leaf the checkpoint predates
                out.append(like)
                continue
            e = entries[name]
            f = directory / e["file"]
            if e["file"] not in opened:
                try:
                    opened[e["file"]] = np.load(f, allow_pickle=False)
                except (OSError, ValueError, EOFError) as exc:
                    raise PortableCheckpointError(f"{f}: cannot read ({exc})") from None
            try:
                a = opened[e["file"]][e["key"]]
            except (KeyError, OSError, ValueError, EOFError) as exc:
                raise PortableCheckpointError(f"{f}: field {name} unreadable ({exc})") from None
            if tuple(a.shape) != tuple(like.shape) or str(a.dtype) != str(like.dtype):
                raise PortableCheckpointError(
                    f"{f}: field {name} is {a.dtype}{list(a.shape)}, this config needs "
                    f"{like.dtype}{list(like.shape)}")
            sharding = getattr(like, "sharding", None)
            out.append(jax.device_put(a, sharding) if sharding is not None else jnp.asarray(a))
    finally:
        for z in opened.values():
            z.close()
    restored = jax.tree_util.tree_unflatten(treedef, out)
    return ts_like.replace(**restored), manifest.get("meta", {})
