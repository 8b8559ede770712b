"""Success rate during training: the evaluation protocol of `python -m telegate_jax.evaluate`
(every segment from its first frame, the deterministic policy, observation noise and
domain randomisation on, pushes off, `eval_seeds` seeds) on a fixed set of the training
library's segments, run on the parameters being trained every `eval_every` updates.
It calls the same rollout and metrics as the CLI (`evaluate.rollout`, `evaluate.metrics`);
nothing here computes a metric of its own.

Config fields: `eval_every` (updates; 0 turns it off), `eval_seeds`,
`eval_segments_per_category` (0: every segment; else at most this many per category,
evenly spaced, as the CLI's `--limit`). Metrics, one value per evaluation:

| key | what |
|---|---|
| eval/sr | share of (segment, seed) episodes never terminated, mean over seeds |
| eval/mpjpe_mm | E_mpjpe on the frames of successful segments (NaN while none succeeds) |
| eval/mpjpe_all_mm | E_mpjpe on every frame before a failure |
| eval/mpjae | E_mpjae (rad), successful segments |
| eval/survived_s | mean seconds an episode ran before it ended |
| eval/sr/CAT, eval/mpjpe_mm/CAT | the same for each motion category CAT the segments hold (e.g. walk, run) |

The first call's compile would stall training: `start` compiles the rollout ahead of
time in a background thread, and the evaluations call that executable; the first one
waits for the compile if it is not done. When it starts is the config's `eval_compile`
(`compile_beside_update`): `after_first_update` (the default: it overlaps the next
updates and slows them while it compiles) or `beside_update` (for the parameters' shapes,
as soon as the training update is lowered, so that it overlaps that update's XLA compile
and GPU autotuning, for a host with cores to spare). Compile only either way: running a
second program beside the update's collectives can stall XLA:CPU.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from telegate_jax import robot
from telegate_jax.evaluate.rollout import (
    Settings,
    batch_size,
    chunk_inputs,
    compile_rollout,
    eval_env,
    eval_params,
    is_gated,
    limit_segments,
    num_steps_for,
    protocol_envs,
    run_envs,
    summarize_envs,
)

METRICS = ("eval/sr", "eval/mpjpe_mm", "eval/mpjpe_all_mm", "eval/mpjae", "eval/survived_s")
EVAL_COMPILE = ("after_first_update", "beside_update")


def compile_beside_update(cfg) -> bool:
    """Whether the evaluation compiles beside the training update's compile (True) or
    after the first update (False), from the config's `eval_compile`."""
    mode = cfg.get("eval_compile", EVAL_COMPILE[0])
    if mode not in EVAL_COMPILE:
        raise ValueError(f"eval_compile {mode!r}: expected one of {list(EVAL_COMPILE)}")
    return mode == "beside_update"


class TrainingEvaluator:
    """`evaluator(params, normalizer) -> {metric: float}` for one training run."""

    def __init__(self, cfg, agent, library, *, compiled: dict | None = None):
        self.settings = Settings(seeds=int(cfg.get("eval_seeds", 2))).validate()
        # the runner starts the compile beside the update's when this is set
        self.beside_update = compile_beside_update(cfg)
        per_cat = int(cfg.get("eval_segments_per_category", 0)) or None
        self.segments = limit_segments(library, per_cat)
        self.seg_ids, self.seeds = protocol_envs(self.segments, self.settings.seeds)
        self.library, self.agent = library, agent
        self.env = eval_env(cfg, compiled, library)
        self.dlib = library.to_device()
        self.env_params = eval_params(self.env, library, self.settings)
        self.num_steps = num_steps_for(library, self.env.max_episode_steps)
        self.fn = compile_rollout(self.env, agent, self.num_steps, compiled)
        self.batch = batch_size(self.settings, len(self.seg_ids))
        present = {int(library.seg_category[i]) for i in self.segments}
        self.categories = tuple(c for i, c in enumerate(robot.CATEGORIES) if i in present)
        self._thread = None
        self._compiled = None   # the ahead-of-time executable, once `start` has built it
        self._error = None
        self.started = False
        self.compile_s = None   # the background lowering and compile, once done

    @property
    def keys(self) -> tuple:
        """Every metric an evaluation returns, in a fixed order (the CSV's columns)."""
        return METRICS + tuple(f"{k}/{c}" for c in self.categories for k in ("eval/sr", "eval/mpjpe_mm"))

    @property
    def num_envs(self) -> int:
        return len(self.seg_ids)

    def _stats(self, fn, params, normalizer):
        stats, _ = run_envs(fn, params, normalizer, self.env_params, self.dlib, self.seg_ids,
                            self.seeds, self.batch, progress=False)
        return stats

    def start(self, params, normalizer, after: threading.Event | None = None):
        """Compile the rollout for these parameters' shapes (arrays, or `jax.ShapeDtypeStruct`s
        before the parameters exist) in a background thread, once `after` is set if given
        (the training update's lowering: this thread's tracing would hold the GIL that it
        needs)."""
        def compile_ahead(*args):
            try:
                if after is not None:
                    after.wait()
                t0 = time.monotonic()
                self._compiled = self.fn.lower(*args).compile()
                self.compile_s = time.monotonic() - t0
            except Exception as exc:  # re-raised by the first evaluation
                self._error = exc

        _, _, args = next(chunk_inputs(params, normalizer, self.env_params, self.dlib, self.seg_ids,
                                       self.seeds, self.batch))
        self._thread = threading.Thread(target=compile_ahead, args=args, name="eval-compile", daemon=True)
        self._thread.start()
        self.started = True

    def close(self):
        """Wait for the background compile: a thread left inside XLA's compiler when the
        interpreter exits aborts the process."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def __call__(self, params, normalizer) -> dict:
        if self._thread is not None:
            self.close()
            if self._error is not None:
                raise self._error
        stats = self._stats(self._compiled or self.fn, params, normalizer)
        summary = summarize_envs(stats, self.seg_ids, self.seeds, self.library, is_gated(self.agent))
        overall = summary["overall"]
        out = {"eval/sr": overall["sr"]["mean"],
               "eval/mpjpe_mm": overall["success"]["mpjpe"]["mean"],
               "eval/mpjpe_all_mm": overall["all"]["mpjpe"]["mean"],
               "eval/mpjae": overall["success"]["mpjae"]["mean"],
               "eval/survived_s": float(np.mean(stats["steps"]) / self.library.fps)}
        for cat, m in summary["categories"].items():
            out[f"eval/sr/{cat}"] = m["sr"]["mean"]
            out[f"eval/mpjpe_mm/{cat}"] = m["success"]["mpjpe"]["mean"]
        return out
