#!/usr/bin/env bash
# GPU-machine helpers, one subcommand per call (run from the project root after
# `source .whl/prelude.sh`; `make gpu-prep` builds the .whl/ wheels and .gpu_data/ clips
# that a call carries). Everything worth keeping is written to $OUT as it goes, so a call
# cut short still returns its logs.
#
#   bench/gpu.sh track        train (first call) or resume (later calls on the same warm
#                             machine) the run runs/$RUN_NAME until DEADLINE_S seconds into
#                             the call (SIGINT: the update in flight, an evaluation and a
#                             checkpoint follow); returns train.log, metrics.csv,
#                             summary.json, config.json and the learning curve with its SR
#                             panel. CONFIG (default experiments/walk_run.py), MOTIONS (default:
#                             the synthetic library), TRAIN_ARGS (more --config.X=Y flags).
#   bench/gpu.sh finish       evaluate runs/$RUN_NAME (SEEDS, default 2, the issue protocol)
#                             and export it: report.tgz (metrics.json, table.md, plots) and
#                             policy.tgz (policy.npz + policy.json) in $OUT
#   bench/gpu.sh envbench     the env step rate against the raw physics, PROFILE (default
#                             fast) at ENVS (default "4096 8192 16384 32768"), one process
#   bench/gpu.sh netbench     the networks' cost per update at each matmul precision
#                             (bench/net_precision.py: PRECISIONS, MICRO_ARGS)
#
# The machine keeps runs/ (the runs, the synthetic library in runs/data and the compilation
# cache in runs/jaxcache) between back-to-back calls; a fresh machine starts from nothing.
set -o pipefail
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
RUN_NAME=${RUN_NAME:-walk_run}
RUN=$PWD/runs/$RUN_NAME
export TELEGATE_JAX_CACHE=${TELEGATE_JAX_CACHE:-$PWD/runs/jaxcache}
export TELEGATE_DATA=${TELEGATE_DATA:-$PWD/runs/data}
unset MUJOCO_GL PYOPENGL_PLATFORM   # the bare machine has no GL loader; nothing here renders
stamp() { echo "[$(date +%H:%M:%S)] $*"; }
motions_flag() { [ -n "${MOTIONS:-}" ] && echo "--motions $MOTIONS"; }

case "${1:-}" in
  track)
    resume=
    if ls "$RUN"/checkpoints/* >/dev/null 2>&1; then
      resume=--resume
      stamp "resuming $RUN from update $(ls "$RUN"/checkpoints | sort -n | tail -1)"
    fi
    mkdir -p "$RUN"
    (while sleep 20; do cp "$RUN/metrics.csv" "$OUT/" 2>/dev/null; done) &
    copier=$!
    stamp "training starts"
    timeout -s INT "${DEADLINE_S:-500}" python -m telegate_jax.train \
        --config "${CONFIG:-experiments/walk_run.py}" $(motions_flag) --run_dir "$RUN" \
        --config.name="$RUN_NAME" --config.checkpoint_every=100 $resume ${TRAIN_ARGS:-} \
        2>&1 | tr '\r' '\n' | grep -v Warning | tee -a "$OUT/train.log" | grep -v '^\[' 
    rc=$?
    kill "$copier" 2>/dev/null
    stamp "training ended ($rc)"
    tail -3 "$OUT/train.log"
    python -m telegate_jax.plots learning-curve "$RUN" --out "$OUT/learning_curve.png"
    cp "$RUN/metrics.csv" "$RUN/summary.json" "$RUN/config.json" "$OUT/" 2>/dev/null
    exit $rc
    ;;
  finish)
    rm -rf /tmp/report /tmp/policy
    stamp "evaluate"
    python -m telegate_jax.evaluate --run "$RUN" $(motions_flag) --seeds "${SEEDS:-2}" --out /tmp/report \
        2>&1 | grep -v Warning | tee "$OUT/evaluate.log"
    rc=$?
    stamp "export"
    python -m telegate_jax.export --run "$RUN" --out /tmp/policy 2>&1 | tee -a "$OUT/evaluate.log"
    tar -C /tmp -czf "$OUT/report.tgz" report
    tar -C /tmp -czf "$OUT/policy.tgz" policy
    stamp "done"
    exit $rc
    ;;
  envbench)
    python -m telegate_jax.envs.bench --profile "${PROFILE:-fast}" --num-envs ${ENVS:-4096 8192 16384 32768} \
        --contacts whole --env-steps "${ENV_STEPS:-393216}" $(motions_flag) --json "$OUT/envbench.json" \
        2>&1 | grep -v Warning | tee "$OUT/envbench.log"
    ;;
  netbench)
    python bench/net_precision.py --repeats 5 --precisions ${PRECISIONS:-float32 tensorfloat32 BF16_BF16_F32} \
        ${MICRO_ARGS:-} --json "$OUT/net_precision.json" 2>&1 | grep -v Warning | tee "$OUT/net_precision.log"
    ;;
  *)
    sed -n '2,25p' "$0" >&2
    exit 2
    ;;
esac
