#!/usr/bin/env bash
# GPU session 3 (issues #5 and #7), one `run` call per subcommand:
#   bench/gpu_session3.sh check         the networks' cost per update at several matmul
#                                       precisions (bench/net_precision.py), then #7's GPU
#                                       check: evaluate a run on the dance clips and render
#                                       it offscreen through EGL (RUN, default .gpu_data/demo_run)
#   bench/gpu_session3.sh ratio M       the env benchmark at 32768 envs (default profile),
#                                       then an M-minute walk_run training (compile included)
#                                       on the same machine: training/env ratio; it fills the
#                                       compilation cache ($TELEGATE_JAX_CACHE) and packs it
#                                       into $OUT/jaxcache.tar.* for a later machine
#   bench/gpu_session3.sh train M       an M-minute run (bench/gpu_session2.sh train), after
#                                       unpacking a carried .gpu_cache/jaxcache.tar.* if any
#   bench/gpu_session3.sh session M     check + ratio in one call (see the case below)
# NET_PRECISION sets the networks' matmul precision (--config.net_precision) for ratio/train.
# Run from the project root on the GPU machine after `source .whl/prelude.sh`, with .whl
# and .gpu_data carried (and .gpu_cache for train). Everything to keep goes to $OUT.
set -o pipefail
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
MOTIONS=${MOTIONS:-.gpu_data/dance}
export TELEGATE_JAX_CACHE=${TELEGATE_JAX_CACHE:-/tmp/telegate_jax_cache}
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
  (cd "$TELEGATE_JAX_CACHE" && ls -la jit_update-* && tar -cf - jit_update-*) |
      split -b 15M -d - "$OUT/jaxcache.tar."
}

case "${1:-}" in
  check)
    run=${RUN:-.gpu_data/demo_run}
    unset MUJOCO_GL
    egl_setup
    stamp "net precision" && python bench/net_precision.py --json "$OUT/net_precision.json" \
        2>&1 | tee "$OUT/net_precision.log"
    stamp "evaluate" && python -m telegate_jax.evaluate --run "$run" --motions "$MOTIONS" \
        --seeds "${SEEDS:-2}" --out /tmp/report 2>&1 | tee /tmp/report.log
    rc=$?
    clip=$(ls "$MOTIONS"/*.npz | head -1)
    stamp "render $clip" && MUJOCO_GL=egl python -m telegate_jax.render --run "$run" \
        --clip "$clip" --out "$OUT/render.gif" --seconds 4 --width 480 --height 360 \
        2>&1 | tee /tmp/render.log
    rc=$((rc || $?))
    cp /tmp/report.log /tmp/render.log /tmp/report/ 2>/dev/null
    tar -C /tmp -czf "$OUT/report.tgz" report
    stamp "done"
    exit $rc
    ;;
  session)  # everything but the long run, in one call of at most ~9.5 min:
    # precision microbenchmark alone on the GPU; then, while the training compiles on the
    # CPU (>= 4 min), the env benchmark, the evaluation and the render in the background
    minutes=${2:?minutes}
    t0=$(date +%s)
    unset MUJOCO_GL
    egl_setup
    mkdir -p /tmp/ratio
    stamp "net precision" && python bench/net_precision.py --repeats 5 \
        --precisions ${MICRO_PRECISIONS:-float32 BF16_BF16_F32_X3 TF32_TF32_F32_X3} \
        --json "$OUT/net_precision.json" 2>&1 | tee /tmp/ratio/net_precision.log
    # the fastest near-float32 algorithm that ran (single-pass TF32 is measured, not chosen)
    NET_PRECISION=$(python -c "import json; r=[x for x in json.load(open('$OUT/net_precision.json'))['rows']
if 'error' not in x and x['precision'] != 'tensorfloat32' and x['grad_rel_err_vs_first'] < 1e-3]; print(min(r, key=lambda x: x['per_update_s'])['precision'] if r else '')")
    echo "$NET_PRECISION" > "$OUT/net_precision.txt"
    stamp "chosen net precision: ${NET_PRECISION:-process-wide}"
    (stamp "env benchmark"; XLA_PYTHON_CLIENT_PREALLOCATE=false python -m telegate_jax.envs.bench \
        --profile default --num-envs 32768 --contacts whole --env-steps 393216 --motions "$MOTIONS" \
        --json /tmp/ratio/bench.json; stamp "env benchmark done"
     stamp "evaluate"; XLA_PYTHON_CLIENT_PREALLOCATE=false python -m telegate_jax.evaluate \
        --run "${RUN:-.gpu_data/demo_run}" --motions "$MOTIONS" --seeds 2 --out /tmp/report
     clip=$(ls "$MOTIONS"/*.npz | head -1)
     stamp "render $clip"; XLA_PYTHON_CLIENT_PREALLOCATE=false MUJOCO_GL=egl python -m telegate_jax.render \
        --run "${RUN:-.gpu_data/demo_run}" --clip "$clip" --out /tmp/report/render.gif --seconds 4 \
        --width 480 --height 360; stamp "background done") > /tmp/ratio/background.log 2>&1 &
    bg=$!
    left=$(( ${CALL_S:-565} - ($(date +%s) - t0) ))
    DEADLINE_S=$((left - 25)) NET_PRECISION=$NET_PRECISION XLA_PYTHON_CLIENT_MEM_FRACTION=.7 \
        bash bench/gpu_session3.sh _train "$minutes" /tmp/ratio
    rc=$?
    wait $bg
    cat /tmp/ratio/background.log | grep -v Warning | tail -25
    tar -C /tmp -czf "$OUT/ratio.tgz" ratio report
    pack_cache
    ls -la "$OUT"
    stamp "done"
    exit $rc
    ;;
  leg1)  # one run in two calls: this one compiles (filling the cache) and trains until
    # CALL_S, with the precision microbenchmark, env benchmark, evaluation and render in the
    # background while the update compiles; `leg2` on the same (warm) machine resumes it
    t0=$(date +%s)
    unset MUJOCO_GL
    egl_setup
    mkdir -p /tmp/ratio
    (stamp "net precision"; XLA_PYTHON_CLIENT_PREALLOCATE=false python bench/net_precision.py \
        --repeats 5 --precisions ${MICRO_PRECISIONS:-float32 BF16_BF16_F32_X3} \
        --json /tmp/ratio/net_precision.json
     stamp "env benchmark"; XLA_PYTHON_CLIENT_PREALLOCATE=false python -m telegate_jax.envs.bench \
        --profile default --num-envs 32768 --contacts whole --env-steps 393216 --motions "$MOTIONS" \
        --json /tmp/ratio/bench.json; stamp "env benchmark done"
     stamp "evaluate"; XLA_PYTHON_CLIENT_PREALLOCATE=false python -m telegate_jax.evaluate \
        --run "${RUN:-.gpu_data/demo_run}" --motions "$MOTIONS" --seeds 2 --out /tmp/report
     clip=$(ls "$MOTIONS"/*.npz | head -1)
     stamp "render $clip"; XLA_PYTHON_CLIENT_PREALLOCATE=false MUJOCO_GL=egl python -m telegate_jax.render \
        --run "${RUN:-.gpu_data/demo_run}" --clip "$clip" --out /tmp/report/render.gif --seconds 4 \
        --width 480 --height 360; stamp "background done") > /tmp/ratio/background.log 2>&1 &
    bg=$!
    left=$(( ${CALL_S:-500} - ($(date +%s) - t0) ))
    DEADLINE_S=$((left - 25)) XLA_PYTHON_CLIENT_MEM_FRACTION=.7 \
        bash bench/gpu_session3.sh _train 20 /tmp/ratio
    rc=$?
    wait $bg
    grep -v Warning /tmp/ratio/background.log | tail -30
    tar -C /tmp -czf "$OUT/leg1.tgz" ratio report
    stamp "done"
    exit $rc
    ;;
  leg2)  # resume leg1's run on the same machine for M more minutes (cache warm)
    RESUME=1 XLA_PYTHON_CLIENT_MEM_FRACTION=.7 bash bench/gpu_session3.sh _train "${2:?minutes}" "$OUT"
    ;;
  ratio)
    minutes=${2:?minutes}
    unset MUJOCO_GL
    mkdir -p /tmp/ratio
    # the benchmark compiles and runs (~2 min) while the training compiles on the CPU
    # (>= 4 min), so the two never share the GPU; the logs' time stamps show it
    stamp "env benchmark (background) and training"
    (XLA_PYTHON_CLIENT_PREALLOCATE=false python -m telegate_jax.envs.bench --profile default \
        --num-envs 32768 --contacts whole --env-steps 393216 --motions "$MOTIONS" \
        --json /tmp/ratio/bench.json > /tmp/ratio/bench.log 2>&1; stamp "env benchmark done" \
        >> /tmp/ratio/bench.log) &
    bench=$!
    XLA_PYTHON_CLIENT_MEM_FRACTION=.7 bash bench/gpu_session3.sh _train "$minutes" /tmp/ratio
    rc=$?
    wait $bench
    cat /tmp/ratio/bench.log
    tar -C /tmp -czf "$OUT/ratio.tgz" ratio
    # the cache, split under the 16 MiB a returned file may hold
    pack_cache
    ls -la "$OUT"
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
  _train)  # MINUTES DEST: walk_run on the dance clips; logs, curve and summary into DEST
    minutes=${2:?minutes}
    dest=${3:?dest}
    mkdir -p "$dest"
    run=/tmp/g1_dance
    [ -n "${RESUME:-}" ] || rm -rf "$run"
    (while sleep 15; do cp "$run/metrics.csv" "$dest/" 2>/dev/null; done) &
    copier=$!
    # SIGINT (Ctrl-C: checkpoint, summary) well before the call's 10-minute limit
    stamp "training starts"
    timeout -s INT "${DEADLINE_S:-560}" python -m telegate_jax.train --config experiments/walk_run.py \
        --motions "$MOTIONS" --run_dir "$run" --config.name=g1_dance \
        --config.max_wall_minutes="$minutes" --config.checkpoint_every=0 --config.tensorboard=False \
        ${NET_PRECISION:+--config.net_precision=$NET_PRECISION} ${RESUME:+--resume} \
        2>&1 | tee "$dest/train.log"
    rc=$?
    stamp "training ended ($rc)"
    kill "$copier" 2>/dev/null
    python -m telegate_jax.plots learning-curve "$run" --out "$dest/learning_curve.png"
    cp "$run/metrics.csv" "$run/summary.json" "$run/config.json" "$dest/" 2>/dev/null
    exit $rc
    ;;
  *)
    echo "usage: $0 check | ratio MINUTES | train MINUTES" >&2
    exit 2
    ;;
esac
