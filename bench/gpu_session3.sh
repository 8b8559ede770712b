#!/usr/bin/env bash
# GPU session 3 (issues #5 and #7), one `run` call per subcommand:
#   bench/gpu_session3.sh check     #7's GPU check: evaluate a run (RUN, default
#                                   .gpu_data/demo_run) on the dance clips and render it
#                                   offscreen through EGL, side by side; then the networks'
#                                   cost per update at several matmul precisions
#                                   (bench/net_precision.py, MICRO_PRECISIONS)
#   bench/gpu_session3.sh ratio     the env benchmark at 32768 envs (default profile) and the
#                                   precision microbenchmark in the background while a walk_run
#                                   training compiles, then that training until CALL_S seconds
#                                   into the call: the training/env ratio on one machine; packs
#                                   the compiled update into $OUT/jaxcache.tar.*; WITH_CHECK=1
#                                   adds `check`'s evaluation and render to the background
#                                   (after the env benchmark; they may overlap the first updates)
#                                   PRECOMPILE=1 also compiles (and runs once) the float32
#                                   update in the background, for a `train` call next
#                                   (NO_MICRO=1 leaves the microbenchmark out, NO_PACK=1 the
#                                   cache packing; RATIO_DIR=$OUT writes every file straight
#                                   to $OUT, so a call cut short still returns them)
#   bench/gpu_session3.sh train M   an M-minute walk_run run on the dance clips (compile
#                                   included), after unpacking a carried
#                                   .gpu_cache/jaxcache.tar.* (the ratio call's cache: with it
#                                   an 8-minute run fits one 10-minute call); on a machine still
#                                   warm from a ratio call the cache is already in runs/jaxcache
#   bench/gpu_session3.sh part M    M minutes more of one walk_run run on the dance clips in
#                                   runs/g1_dance, which a warm machine keeps between calls:
#                                   the first call starts it, later ones resume it (exactly)
#                                   (RUN_NAME=NAME: runs/NAME instead)
# CONFIG and TRAIN_ARGS replace the walk_run config and add options (a CPU dry run: the smoke
# config); NET_PRECISION sets the networks' matmul precision (--config.net_precision) for ratio/train;
# the cache only fits a run of the same code, config, card and software.
# Run from the project root on the GPU machine after `source .whl/prelude.sh`, with .whl,
# .gpu_data and .gl carried (and .gpu_cache for train). Everything to keep goes to $OUT.
set -o pipefail
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
MOTIONS=${MOTIONS:-.gpu_data/dance}
# under the ignored runs/: the device keeps it between calls on a warm machine
export TELEGATE_JAX_CACHE=${TELEGATE_JAX_CACHE:-$PWD/runs/jaxcache}
stamp() { echo "[$(date +%H:%M:%S)] $*"; }
# EGL for offscreen MuJoCo: the bare machine lacks the GL loader libraries; carry .gl/
# (the .debs named in the device notes) and they are unpacked here
egl_setup() {
  if ls .gl/*.deb >/dev/null 2>&1; then
    for f in .gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
  fi
  local vendor=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
  [ -f "$vendor" ] && export __EGL_VENDOR_LIBRARY_FILENAMES=$vendor
  return 0
}
# the training update's cache entries (the minutes-long compile), split under the 16 MiB
# a returned file may hold, for a later machine to carry back in .gpu_cache/
pack_cache() {
  (cd "$TELEGATE_JAX_CACHE" && ls -la jit_update-* >&2 && tar -cf - jit_update-*) |
      split -b 15M -d - "$OUT/jaxcache.tar."
}

# one float32 walk_run update (the same program as `_train`'s): fills the compilation cache
precompile_f32() {
  stamp "float32 update: compile and one update (background)"
  XLA_PYTHON_CLIENT_PREALLOCATE=false python -m telegate_jax.train --config experiments/walk_run.py \
      --motions "$MOTIONS" --run_dir /tmp/precompile --config.name=g1_dance --config.num_updates=1 \
      --config.checkpoint_every=0 --config.tensorboard=False 2>&1 | tr '\r' '\n' | tail -3
  stamp "float32 update compiled"
}

# #7's GPU check: evaluate RUN on the dance clips and render it through EGL, side by side
seven_check() {
  local run=${RUN:-.gpu_data/demo_run} clip
  mkdir -p /tmp/report
  clip=$(ls "$MOTIONS"/*.npz | head -1)
  stamp "render $clip (background)"
  (XLA_PYTHON_CLIENT_PREALLOCATE=false MUJOCO_GL=${RENDER_GL:-egl} python -m telegate_jax.render --run "$run" \
      --clip "$clip" --out /tmp/report/render.gif --seconds 4 --width 480 --height 360 \
      > /tmp/report/render.log 2>&1; echo "render exit $?" >> /tmp/report/render.log) &
  local render=$!
  stamp "evaluate" && XLA_PYTHON_CLIENT_PREALLOCATE=false python -m telegate_jax.evaluate \
      --run "$run" --motions "$MOTIONS" --seeds "${SEEDS:-2}" --out /tmp/report 2>&1 |
      grep -v Warning | tee /tmp/report/evaluate.log
  local rc=$?
  wait $render
  grep -v Warning /tmp/report/render.log | tail -5
  stamp "#7 done"
  return $rc
}

case "${1:-}" in
  check)  # #7 first, then the microbenchmark
    unset MUJOCO_GL
    egl_setup
    seven_check
    rc=$?
    tar -C /tmp -czf "$OUT/report.tgz" report
    stamp "net precision" && python bench/net_precision.py --repeats 5 \
        --precisions ${MICRO_PRECISIONS:-float32 BF16_BF16_F32_X3 TF32_TF32_F32_X3} ${MICRO_ARGS:-} \
        --json "$OUT/net_precision.json" 2>&1 | grep -v Warning | tee "$OUT/net_precision.log"
    stamp "done"
    exit $rc
    ;;
  ratio)  # the env benchmark first: it finishes (~2 min) while the update still compiles
    # (~4.2 min on an H100), so its rate is the GPU's alone. Session 4 ran the microbenchmark
    # first: its compile, slowed by the update's, pushed the env benchmark into the training
    # updates and both rates dropped (the logs' stamps show such overlaps)
    t0=$(date +%s)
    unset MUJOCO_GL
    egl_setup
    dir=${RATIO_DIR:-/tmp/ratio}  # RATIO_DIR=$OUT: every file straight back, even from a cut call
    mkdir -p "$dir"
    (stamp "env benchmark"; XLA_PYTHON_CLIENT_PREALLOCATE=false python -m telegate_jax.envs.bench \
        --profile default --num-envs 32768 --contacts whole --env-steps 393216 --motions "$MOTIONS" \
        --json "$dir/bench.json"; stamp "env benchmark done"
     if [ -z "${NO_MICRO:-}" ]; then
       stamp "net precision (may overlap the first updates: timings indicative only)"
       XLA_PYTHON_CLIENT_PREALLOCATE=false python bench/net_precision.py \
          --repeats 5 --precisions ${MICRO_PRECISIONS:-float32 BF16_BF16_F32_X3} \
          --json "$dir/net_precision.json"
     fi
     [ -n "${WITH_CHECK:-}" ] && seven_check
     stamp "background done") > "$dir/background.log" 2>&1 &
    bg=$!
    pre=
    fraction=.7
    if [ -n "${PRECOMPILE:-}" ]; then  # it and the env benchmark share the GPU's memory
      fraction=.45
      rm -rf /tmp/precompile
      precompile_f32 > "$dir/precompile.log" 2>&1 &
      pre=$!
    fi
    left=$(( ${CALL_S:-500} - ($(date +%s) - t0) ))
    DEADLINE_S=$((left - 25)) XLA_PYTHON_CLIENT_MEM_FRACTION=$fraction \
        bash bench/gpu_session3.sh _train 60 "$dir"
    rc=$?
    wait $bg $pre
    grep -v Warning "$dir/background.log" | tail -30
    [ -n "$pre" ] && grep -v Warning "$dir/precompile.log"
    [ "$dir" = /tmp/ratio ] && tar -C /tmp -czf "$OUT/ratio.tgz" ratio $([ -d /tmp/report ] && echo report)
    [ -z "${NO_PACK:-}" ] && pack_cache
    stamp "done"
    exit $rc
    ;;
  train)
    minutes=${2:?minutes}
    unset MUJOCO_GL
    if ls .gpu_cache/jaxcache.tar.* >/dev/null 2>&1; then
      mkdir -p "$TELEGATE_JAX_CACHE" && cat .gpu_cache/jaxcache.tar.* | tar -C "$TELEGATE_JAX_CACHE" -xf -
      stamp "unpacked the carried compilation cache: $(ls "$TELEGATE_JAX_CACHE" | wc -l) files"
    fi
    XLA_PYTHON_CLIENT_MEM_FRACTION=.7 bash bench/gpu_session3.sh _train "$minutes" "$OUT"
    ;;
  part)
    unset MUJOCO_GL
    RUN_DIR=$PWD/runs/${RUN_NAME:-g1_dance} KEEP_RUN=1 XLA_PYTHON_CLIENT_MEM_FRACTION=.7 \
        bash bench/gpu_session3.sh _train "${2:?minutes}" "$OUT"
    ;;
  _train)  # MINUTES DEST: walk_run on the dance clips; logs, curve and summary into DEST
    minutes=${2:?minutes}
    dest=${3:?dest}
    mkdir -p "$dest"
    run=${RUN_DIR:-/tmp/g1_dance}
    resume=
    if [ -n "${KEEP_RUN:-}" ] && ls "$run"/checkpoints/* >/dev/null 2>&1; then
      resume=--resume
      stamp "resuming $run from $(ls "$run"/checkpoints | sort -n | tail -1)"
    else
      rm -rf "$run"
    fi
    (while sleep 15; do cp "$run/metrics.csv" "$dest/" 2>/dev/null; done) &
    copier=$!
    # SIGINT (Ctrl-C: checkpoint, summary) well before the call's 10-minute limit
    stamp "training starts"
    timeout -s INT "${DEADLINE_S:-560}" python -m telegate_jax.train --config "${CONFIG:-experiments/walk_run.py}" \
        --motions "$MOTIONS" --run_dir "$run" --config.name=g1_dance \
        --config.max_wall_minutes="$minutes" --config.checkpoint_every=0 --config.tensorboard=False \
        ${NET_PRECISION:+--config.net_precision=$NET_PRECISION} $resume ${TRAIN_ARGS:-} \
        2>&1 | tee "$dest/train.log"
    rc=$?
    stamp "training ended ($rc)"
    kill "$copier" 2>/dev/null
    python -m telegate_jax.plots learning-curve "$run" --out "$dest/learning_curve.png"
    cp "$run/metrics.csv" "$run/summary.json" "$run/config.json" "$dest/" 2>/dev/null
    exit $rc
    ;;
  *)
    echo "usage: $0 check | ratio | train MINUTES | part MINUTES" >&2
    exit 2
    ;;
esac
