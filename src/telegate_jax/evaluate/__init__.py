"""Evaluate trained runs: success rate, tracking errors, SR versus threshold, switching
smoothness and VAE prediction error (docs/design.md "Evaluation"; the paper's Sec. V).

    python -m telegate_jax.evaluate --run runs/walk_run [--run runs/gate ...] \\
        [--motions PATH ...] [--seeds 4] [--out report/NAME] [--noise-scale 1] [--pushes]
        [--randomize-scale 1] [--batch N] [--limit N (segments per category: a quick look)]

Writes OUT/metrics.json, OUT/table.md (the paper's layout), OUT/sr_vs_threshold.png,
OUT/vae_prediction.png (runs whose agent has a VAE prior) and OUT/switching.png (gated
runs: agents with a `choice`); with several such runs the last two get a `_<run>` suffix.

Protocol. Every segment starts at its first frame from the reference state (plus the
randomised initial joint offset); the policy is deterministic (the actor's mean with
z = mu; a gate takes its argmax); observation noise is on, pushes are off and the domain
randomisation is on by default (`--noise-scale`, `--pushes`, `--randomize-scale`). Each
seed draws new randomisation and noise for every segment (the env key is
fold_in(PRNGKey(seed), segment), so a result does not depend on how envs are batched).
All segments x seeds run as parallel envs in chunks of `--batch`, the last one padded so
every chunk has one compiled shape; several devices split each chunk. Without
`--motions` the runs' own library is used (the synthetic one, restricted to the union
of their expert groups).

Per-frame metrics compare the robot after each control step with the reference frame it
was tracking (pure functions of the two states, `frame_errors`):
- E_mpjpe (mm): mean over the tracked bodies (`robot.TRACKED_BODIES`, the ones a mocap
  suit sees, less the pelvis, whose error in its own frame is zero) of |p - p_ref|, each
  relative to its pelvis in its pelvis frame (as the termination rule measures them);
- E_mpjae (rad): mean |q - q_ref| over the 29 joints;
- E_plve (mm/frame): |v - v_ref| of the pelvis linear velocity, each in its own pelvis
  frame, times the control dt (0.02 s).
A segment fails when the env terminates it (a tracked body > 0.5 m off, a shoulder
height > 0.3 m off, or a non-finite state); SR is the share of segments that never fail.
Errors count the frames up to a failure (the failing frame, possibly non-finite, is left
out) and pool them frame-weighted: "success" over the frames of successful segments (the
paper's tables; failed segments would otherwise add their easy early frames), "all"
over every counted frame. Per category and overall: mean +- std (population) over seeds.
- SR versus threshold d: a segment succeeds when it never fails and its largest
  tracked-body error stays <= d (at d = 0.5 m this is SR).
- Switching (agents with `choice`): |dq_target| (deg/frame) = mean over the 29 joints of
  the change of the applied target between consecutive control steps, at steps where
  the chosen expert changed and at the others; expert use = share of steps per expert.
- VAE prediction (agents with `predict_future` and a prior): mean absolute error of the
  predicted M_t^+ (z = mu) against the clean true one: pelvis height (mm) and joint
  positions (rad), per future offset (+5, +10, +20 frames).

Layout: `metrics` (per-frame errors, per-segment sums, aggregation over seeds),
`rollout` (the jitted evaluation rollout and its batching), `report` (metrics.json,
table.md, plots), `in_training` (the same protocol every `eval_every` training updates),
`cli` (this command). Importing the package loads no CLI and no plotting.
"""

from telegate_jax.evaluate.metrics import (  # noqa: F401
    THRESHOLDS,
    frame_errors,
    mean_std,
    seed_metrics,
    segment_stats,
    segment_table,
    sr_vs_threshold,
    summarize,
)
from telegate_jax.evaluate.rollout import (  # noqa: F401
    NUM_TRACE,
    EvaluationError,
    Settings,
    compile_rollout,
    env_keys,
    eval_env,
    eval_params,
    evaluate_run,
    first_segment_per_category,
    limit_segments,
    make_rollout,
    num_steps_for,
    run_envs,
)
