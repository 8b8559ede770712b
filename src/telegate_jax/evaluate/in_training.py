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
time in a background thread (the runner starts it once the first update is done, so it
overlaps the next updates, not the first one's compile; compile only: running a second
program beside the update's collectives can stall XLA:CPU), and the evaluations
call that executable; the first one waits for the compile if it is not done.
"""

from __future__ import annotations

import threading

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


class TrainingEvaluator:
    """`evaluator(params, normalizer) -> {metric: float}` for one training run."""

    def __init__(self, cfg, agent, library, *, compiled: dict | None = None):
        self.settings = Settings(seeds=int(cfg.get("eval_seeds", 2))).validate()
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

    def start(self, params, normalizer):
        """Compile the rollout for these parameters' shapes in a background thread."""
        def compile_ahead(*args):
            try:
                self._compiled = self.fn.lower(*args).compile()
            except Exception as exc:  # re-raised by the first evaluation
                self._error = exc

        _, _, args = next(chunk_inputs(params, normalizer, self.env_params, self.dlib, self.seg_ids,
                                       self.seeds, self.batch))
        self._thread = threading.Thread(target=compile_ahead, args=args, name="eval-compile", daemon=True)
        self._thread.start()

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
