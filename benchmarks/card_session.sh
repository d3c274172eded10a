#!/usr/bin/env bash
# One session's GPU measurements for "the card at full speed", in the order that decides the most, on one warm
# machine after benchmarks/warp_wheel.sh has stashed build/warp/c1 and c2 (carry build/warp/c3 in both calls):
#
#   bash benchmarks/card_session.sh 1   # installs c3 (and the Warp kernels built ahead of time that `warp_wheel.sh
#                                       # kernels` put there: NO_KERNELS=1 leaves them out); the plain user command
#                                       # at seed 0 with JAX's cache cold;
#                                       # the physics' latency under Warp (benchmarks/step_latency.py: D'Claw's
#                                       # fast and fast-10x10ms profiles, the solver loops without conditional
#                                       # graph nodes, another graph capture mode, 8,192 envs, DoubleArmPick) and
#                                       # a profile of one Warp control step; the plain command again, warm (the
#                                       # log's compile figures: which programs the persistent cache held, what
#                                       # Warp built)
#   bash benchmarks/card_session.sh 2   # the plain command with --physics fast-10x10ms at seeds 0-4 (caches warm
#                                       # for Warp, each a time limit), then evaluate.py --episodes 100 of seed 0's
#
# WARP_DIR (default build/warp/c3): the folder that stage 1 installs from. Two calls instead of three: with
# results/ moved aside (the tracked tree is then ~2 MB), `PART_MIB=60 bash benchmarks/warp_wheel.sh resplit
# build/warp2`, stash build/warp2/c1, then stage 1 with WARP_DIR=build/warp2/c2 (carry it).
# LATENCY_ONLY=1: stage 1 without the two training runs (where the session's device time is short).
# A call returns at most 8 files, so every item is packed into $OUT/<n>-<name>.tgz as soon as it ends (a call cut
# short returns what it finished). Every log starts with the card's name (card_<stage>.txt, env.txt).
set -uo pipefail
stage=${1:?stage 1 or 2}
export PYTHONPATH=$PWD:/tmp/site${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
OUT=${OUT:?}; SCRATCH=${SCRATCH:-/tmp/card}
mkdir -p "$SCRATCH"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader | tee "$OUT/card_$stage.txt"
n=0
pack() {  # pack NAME: $SCRATCH/NAME into $OUT/<n>-NAME.tgz
  n=$((n + 1)); tar czf "$OUT/$stage$n-$1.tgz" -C "$SCRATCH" "$1"
}
# DEADLINE (a Unix time, default in 9.5 minutes): an item that could end past it is skipped, said in skipped.txt
DEADLINE=${DEADLINE:-$(( $(date +%s) + 570 ))}
fits() {  # fits SECONDS NAME: whether an item of at most SECONDS ends before DEADLINE
  if [ $(( $(date +%s) + $1 )) -gt "$DEADLINE" ]; then echo "skipped $2: $1 s would pass the deadline" | tee -a "$OUT/skipped.txt"; return 1; fi
}
ttt() {  # ttt NAME LIMIT [SEED [EXTRA]]: the plain user command (benchmarks/ttt_device.sh preset)
  fits $(( $2 + 60 )) "$1" || return 0
  SEED=${3:-0} EXTRA=${4:-} OUT=$SCRATCH bash benchmarks/ttt_device.sh auto "$1" "$2" preset > "$SCRATCH/$1.stdout" 2>&1
  mv "$SCRATCH/$1.stdout" "$SCRATCH/$1/stdout.txt"
  # what Warp's kernel cache holds afterwards (a run killed in its warm-up never logs it)
  { echo "warp kernel modules after: $(ls -d ~/.cache/warp/*/wp_* 2>/dev/null | wc -l)"
    du -sh ~/.cache/warp 2>/dev/null; } | tee -a "$SCRATCH/$1/env.txt"
  grep -E "^(warmup|Warp kernels|compiled|target reached|time limit)|check " "$SCRATCH/$1/train.log" | head -n 12
  tail -n 2 "$SCRATCH/$1/train.log"
  pack "$1"
}
if [ "$stage" = 1 ]; then
  bash benchmarks/warp_wheel.sh install "${WARP_DIR:-build/warp/c3}" > "$OUT/install.log" 2>&1 || { tail "$OUT/install.log"; exit 3; }
  tail -n 2 "$OUT/install.log"
  [ "${LATENCY_ONLY:-0}" = 1 ] || ttt seed0_cold 120
  mkdir -p "$SCRATCH/latency"
  timeout $(( DEADLINE - $(date +%s) )) python3 benchmarks/step_latency.py --out "$SCRATCH/latency" --time-limit 150 --deadline $(( DEADLINE - 25 )) --steps 40 --repeats 5 \
    --cases warp:fast:64 warp:fast-10x10ms:64 warp:fast+warp.graph_conditional=0:64 \
      warp:fast-10x10ms+warp.graph_conditional=0:64 warp:fast+warp.graph_mode=WARP_STAGED:64 \
      warp:fast-10x10ms+iterations=3:64 warp:fast:8192 warp:fast-10x10ms:8192 \
      DoubleArmPick/warp:fast:64 DoubleArmPick/warp:fast:8192 DoubleArmPick/jax:fast:64 \
    --trace-envs 64 --trace-impl warp --trace-calls 3 > "$SCRATCH/latency/log.txt" 2>&1
  grep -E "envs:|FAILED|skipped|trace" "$SCRATCH/latency/log.txt" | cut -c1-220
  pack latency
  [ "${LATENCY_ONLY:-0}" = 1 ] || ttt seed0_warm 80
else
  for s in 0 1 2 3 4; do ttt "s${s}_fast10" 75 "$s" "--physics fast-10x10ms"; done
  run=/tmp/ttt/s0_fast10/run
  if [ -f "$run/policy_protagonist.npz" ]; then
    mkdir -p "$SCRATCH/s0_fast10_eval100"
    timeout 120 python3 evaluate.py "$run" --episodes 100 --out "$SCRATCH/s0_fast10_eval100/eval.json" \
      > "$SCRATCH/s0_fast10_eval100/log.txt" 2>&1
    echo "evaluate rc $?" >> "$SCRATCH/s0_fast10_eval100/log.txt"
    tail -n 12 "$SCRATCH/s0_fast10_eval100/log.txt"
    pack s0_fast10_eval100
  fi
fi
