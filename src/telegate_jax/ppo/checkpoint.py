"""Orbax checkpoints that resume a run exactly.

A checkpoint holds the whole `TrainState`: parameters, optimiser state, observation
normaliser, curriculum, every env's state, the per-env policy keys, the trainer key and
the update counter. The env states' MJX `Data` is stored compactly (qpos, qvel, solver
warm start, time): `mjx.step` recomputes every other field from those before reading
it, so a restored run continues bit for bit.

Checkpoints live in `RUN/checkpoints/<update>/`; only finite states are ever saved, so a
run that diverges keeps its last good checkpoint.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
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


def expand(ts: TrainState, template_data) -> TrainState:
    """Put compact env data back into a batched MJX template (any sharding)."""
    c = ts.env_state.data
    n = c.qpos.shape[0]
    full = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), template_data)
    full = full.replace(qpos=c.qpos, qvel=c.qvel, qacc_warmstart=c.qacc_warmstart, time=c.time)
    return ts.replace(env_state=ts.env_state.replace(data=full))


class Checkpointer:
    def __init__(self, run_dir, max_to_keep: int = 3):
        self.directory = Path(run_dir).resolve() / "checkpoints"
        self.manager = ocp.CheckpointManager(
            self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True))

    def latest(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, ts: TrainState) -> None:
        self.manager.save(step, args=ocp.args.StandardSave(compact(ts)), force=True)
        self.manager.wait_until_finished()

    def restore(self, ts_like: TrainState, template_data, step: int | None = None) -> TrainState:
        """Restore into the shapes, dtypes and shardings of `ts_like`."""
        step = self.latest() if step is None else step
        if step is None:
            raise FileNotFoundError(f"{self.directory}: no checkpoint to resume from")
        abstract = jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=getattr(x, "sharding", None)),
            compact(ts_like))
        try:
            restored = self.manager.restore(step, args=ocp.args.StandardRestore(abstract))
        except Exception as exc:  # orbax raises many types for a damaged checkpoint
            raise RuntimeError(f"{self.directory / str(step)}: cannot restore checkpoint "
                               f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]})") from None
        return expand(restored, template_data)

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
        try:
            tree = manager.restore(step, args=ocp.args.StandardRestore())
        except Exception as exc:  # orbax raises many types for a damaged checkpoint
            raise RuntimeError(f"{directory / str(step)}: cannot read checkpoint "
                               f"({type(exc).__name__}: {str(exc).splitlines()[0][:200]})") from None
    finally:
        manager.close()
    return step, tree
