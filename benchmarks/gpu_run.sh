#!/usr/bin/env bash
# The GPU measurements of the pushing scene, in the order they are run on one GPU machine.
#
#   bash benchmarks/gpu_run.sh OUT [sweep] [mjx] [acc] [warp]
#
# sweep: the 1024-learner sweep through the CLI (4 noise levels x 256 random seeds x 150
#        rollouts; the GPU preset and its physics check apply), wall time included
# mjx:   raw mjx.step against the full pushing step per solver variant and batch
# acc:   the box after 10 s of the demonstration, MJX float32 against MuJoCo C float64
# warp:  MuJoCo Warp and MJX-on-Warp on the same scene (needs mujoco-warp and warp-lang)
# Results: OUT/sweep1024/ (summary.json, results.csv.gz, wall_s.txt) and OUT/gpu_scene_*.json/.md.
set -u
out=${1:?OUT folder}; shift
mkdir -p "$out"
tag=$(date -u +%Y%m%d)
for part in "$@"; do
  case $part in
    sweep)
      SECONDS=0
      python3 -m saphari_jax.cli sweep --xi-x 0.005 0.01 0.02 0.04 --seeds $(seq 0 255) --rollouts 150 --ablation false \
        --no-plots --no-progress --out "$out/sweep1024" 2>&1 | tail -6
      echo "$SECONDS" > "$out/sweep1024/wall_s.txt"
      rm -f "$out/sweep1024/checkpoint.npz"; gzip -f "$out/sweep1024/results.csv" ;;
    mjx)
      python3 -m benchmarks.bench_gpu_scene --parts mjx --variants default ls4 fast fast_pyramidal_ls2 \
        --batches 8192 32768 131072 --out "$out" --tag "${tag}_mjx" --budget-s 240 2>&1 | tail -12 ;;
    acc)
      python3 -m benchmarks.bench_gpu_scene --parts acc --variants default ls4 fast fast_pyramidal_ls2 --out "$out" \
        --tag "${tag}_acc" --budget-s 120 2>&1 | tail -8 ;;
    warp)
      python3 -m benchmarks.bench_gpu_scene --parts warp mjxwarp --variants default ls4 \
        --warp-batches 32768 131072 --mjxwarp-batches 32768 --out "$out" --tag "${tag}_warp" --budget-s 240 2>&1 | tail -12 ;;
  esac
done
