#!/usr/bin/env bash
# The GPU measurements, in the order they are run on one GPU machine (each part fits one call there).
#
#   bash benchmarks/gpu_run.sh OUT PART...
#
# native: the engines' throughput, MuJoCo C over this host's threads (benchmarks.bench_engines)
# mjx:    ... MJX (JAX, float32 with the GPU preset)
# warp:   ... MuJoCo Warp (needs the [warp] extra), the box after 10 s against MuJoCo C float64, and
#         the fit of `--backend auto`'s throughput model (saphari_jax/engine/throughput.json, also OUT/)
# sweep:  the 1024-learner sweep through the CLI (4 noise levels x 256 random seeds x 150 rollouts,
#         --backend auto), wall time in OUT/sweep1024/wall_s.txt
# push:   the default `saphari-jax push` through the CLI (--backend auto), wall time in OUT/push_default/wall_s.txt
# vary NAME...: learning in a varied scene (benchmarks/vary_runs.json: NAME -> push flags), each a whole
#         `saphari-jax push` with its attractor-only twins and its deterministic control, the NAMEs side by
#         side, each on its share of the cores; runs live in results/vary/NAME and resume where an earlier
#         call stopped (VARY_LIMIT s, default 540); outputs and checkpoint are copied to OUT/vary/NAME (a run
#         can go on elsewhere: `saphari-jax push --resume --out` that folder)
# Each part merges its rows into OUT/engines.json.
set -u
out=${1:?OUT folder}; shift
mkdir -p "$out"
bench() { python3 -m benchmarks.bench_engines --out "$out" --merge "$@" 2>&1 | grep -v '^Warp CUDA'; }
if [ "${1:-}" = vary ]; then
  shift
  ncpu=$(nproc); per=$(( ncpu / $# )); i=0
  [ "$per" -ge 1 ] || { echo "gpu_run.sh vary: $# runs on $ncpu cores; give at most $ncpu names" >&2; exit 2; }
  for name in "$@"; do
    flags=$(python3 -c "import json,sys; print(' '.join(json.load(open('benchmarks/vary_runs.json'))[sys.argv[1]]))" "$name")
    mkdir -p "results/vary"
    lo=$(( i * per )); hi=$(( i == $# - 1 ? ncpu - 1 : lo + per - 1 )); i=$(( i + 1 ))
    # each run on its own cores: MuJoCo's thread pools do not share cores well
    # shellcheck disable=SC2086
    timeout "${VARY_LIMIT:-540}" taskset -c "$lo-$hi" python3 -m saphari_jax.cli push --resume --no-progress \
      --no-video --out "results/vary/$name" $flags >> "results/vary/$name.log" 2>&1 &
  done
  wait
  for name in "$@"; do
    tail -2 "results/vary/$name.log"
    mkdir -p "$out/vary/$name"
    for f in metrics.json claims.md updates.csv learning_curve.png velocity.png stiffness.png checkpoint.npz; do
      [ -f "results/vary/$name/$f" ] && cp "results/vary/$name/$f" "$out/vary/$name/"
    done
    sed "s#results/vary/#OUT/vary/#g" "results/vary/$name.log" > "$out/vary/$name/push.log"
  done
  exit 0
fi
for part in "$@"; do
  case $part in
    native) bench --parts native arm --arm-batches 16 512 ;;
    mjx)    bench --parts mjx --mjx-batches 512 8192 ;;
    warp)   bench --parts warp arm --native-batches --arm-batches 512 8192 32768 --buffer-batches 32768 131072 --accuracy --fit
            cp saphari_jax/engine/throughput.json "$out/" ;;
    sweep)
      SECONDS=0
      python3 -m saphari_jax.cli sweep --xi-x 0.005 0.01 0.02 0.04 --seeds $(seq 0 255) --rollouts 150 --ablation false \
        --no-plots --no-progress --out "$out/sweep1024" > "$out/sweep1024.log" 2>&1
      echo "$SECONDS" > "$out/sweep1024/wall_s.txt"
      sed -i "s#$out/#OUT/#g" "$out/sweep1024.log"  # no machine paths in the committed log
      tail -8 "$out/sweep1024.log"
      rm -f "$out/sweep1024/checkpoint.npz"; gzip -f "$out/sweep1024/results.csv" ;;
    push)
      SECONDS=0
      python3 -m saphari_jax.cli push --no-progress --out "$out/push_default" > "$out/push_default.log" 2>&1
      echo "$SECONDS" > "$out/push_default/wall_s.txt"
      sed -i "s#$out/#OUT/#g" "$out/push_default.log"
      tail -8 "$out/push_default.log"
      rm -f "$out/push_default/checkpoint.npz" ;;
  esac
done
