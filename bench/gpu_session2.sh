#!/usr/bin/env bash
# GPU session 2 (issues #4 and #5), one `run` call per subcommand:
#   bench/gpu_session2.sh bench        env benchmark: fast profile at 4096/16384/32768 envs,
#                                      default profile at 32768 with the cost breakdown
#   bench/gpu_session2.sh train M      ~M-minute expert training on the g1_moves dance clips
#                                      (walk_run config: paper hyperparameters, 32768 envs),
#                                      learning curve, metrics.csv, summary.json
# Run from the project root on the GPU machine, after `source .whl/prelude.sh`, with
# .whl and .gpu_data carried. Everything to keep goes to $OUT (default /tmp/out).
set -o pipefail
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
MOTIONS=${MOTIONS:-.gpu_data/dance}

case "${1:-}" in
  bench)
    python -m telegate_jax.envs.bench --profile fast --num-envs 4096 16384 32768 \
        --breakdown default:32768 --contacts whole --env-steps "${ENV_STEPS:-393216}" \
        --compile-threads "${THREADS:-8}" --motions "$MOTIONS" --json "$OUT/bench.json" \
        2>&1 | tee "$OUT/bench.log"
    ;;
  train)  # the same steps as bench/gpu_session3.sh _train (which adds a SIGINT deadline)
    DEADLINE_S=${DEADLINE_S:-590} bash bench/gpu_session3.sh _train "${2:?minutes}" "$OUT"
    ;;
  *)
    echo "usage: $0 bench | train MINUTES" >&2
    exit 2
    ;;
esac
