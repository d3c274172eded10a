#!/usr/bin/env bash
# The DClawTurnFixed GPU sessions behind benchmarks/RESULTS.md. Every result lands in $OUT.
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh env     # raw env throughput (both tasks, both profiles), drift
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh train   # Adv-SAC (alpha 0.6) and SAC, gpu preset; Table I evaluation
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh pick    # DoubleArmPick SAC and Adv-SAC, gpu preset; their evaluation
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh perf    # SAC updates/s vs brax, brax SAC race, population of 8 vs 1
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh pop     # D'Claw populations of SEEDS seeds (Adv-SAC alpha 0.6; SAC)
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh popeval # Table I over the populations' seeds; exploitability
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh warp    # raw env throughput of both tasks, MJX's Warp backend next to JAX's
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh warptrain # a few training chunks of both tasks under both backends
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh rollout # raw env steps/s and the training rollout's, both tasks, 1k-32k envs
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh sacgap  # the SAC population's Table I (100 episodes, MJX) and ROBEL's side
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh updates # SAC updates and brax: scan unroll 1 and 4, CUDA graphs
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh recipe  # time to target of recipe variants, WAVES of concurrent runs
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh ttt     # time to target alone on the card: RECIPE (+EXTRA), 5 seeds of it, gpu
#                                                    # (BEST_OF=dir: the best variant of a recipe summary; a limit 0 skips;
#                                                    #  PICK_LIMIT=s adds DoubleArmPick Adv-SAC's time to 50 %)
#   OUT=dir bash benchmarks/run_dclaw_gpu.sh seeds   # SEEDS-seed populations per method, PRESET (+EXTRA), equal budgets; Table I
# Environment: ALGOS (default "adv-sac sac"), TRAIN_LIMIT seconds per run (default 140), EVAL=0 skips evaluation,
# SEEDS (default 3), PICK_ITERATIONS (default: the preset's). On a lent device machine, run modes through
# benchmarks/device_call.sh, which packs each mode's files into one archive (a call returns at most 8 files).
set -u -o pipefail
OUT=${OUT:-results_gpu}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
TRAIN_LIMIT=${TRAIN_LIMIT:-140}
log() { grep -v "import warp" | tee -a "$OUT/session_$1.log"; }
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>&1 | log "$1"
python3 -c "import jax, mujoco; print('jax', jax.__version__, 'mujoco', mujoco.__version__, jax.devices())" 2>&1 | log "$1"
if [ "$1" = env ]; then
  timeout 150 python3 benchmarks/env_throughput.py --profiles fast --batch-sizes 1 1024 4096 8192 16384 32768 65536 \
    --steps 10 --out "$OUT/throughput_dclaw_fast.json" 2>&1 | log env
  timeout 100 python3 benchmarks/env_throughput.py --profiles faithful --batch-sizes 1 1024 8192 32768 \
    --steps 2 --max-seconds 20 --out "$OUT/throughput_dclaw_faithful.json" 2>&1 | log env
  timeout 120 python3 benchmarks/env_throughput.py --task DoubleArmPick --profiles fast faithful \
    --batch-sizes 1024 8192 32768 --steps 10 --max-seconds 20 --out "$OUT/throughput_double_arm.json" 2>&1 | log env
  timeout 70 python3 benchmarks/physics_drift.py --batch 128 --out "$OUT/drift.json" 2>&1 | log env
fi
if [ "$1" = train ]; then
  for algo in ${ALGOS:-adv-sac sac}; do
    timeout $((TRAIN_LIMIT + 100)) python3 train.py --task DClawTurnFixed --algo $algo --alpha 0.6 --preset gpu \
      --out "runs/$algo" --time-limit "$TRAIN_LIMIT" 2>&1 | log train
  done
  [ "${EVAL:-1}" = 1 ] && timeout 150 python3 evaluate.py runs/adv-sac ${SAC_RUN:-runs/sac} --adversary-from runs/adv-sac \
    --episodes 100 --alphas 0,0.5,0.8,1.0 --out "$OUT/table1.json" 2>&1 | log train
  tar czf "$OUT/runs.tgz" runs/*/config.json runs/*/metrics.jsonl runs/*/policy_*.npz 2>/dev/null
fi
if [ "$1" = pick ]; then  # DoubleArmPick, gpu preset: SAC (second robot locked) and Adv-SAC, then their evaluation
  for algo in ${ALGOS:-sac adv-sac}; do
    timeout $((TRAIN_LIMIT + 100)) python3 train.py --task DoubleArmPick --algo $algo --preset gpu \
      ${PICK_ITERATIONS:+--iterations $PICK_ITERATIONS} --out "runs/pick-$algo" --time-limit "$TRAIN_LIMIT" 2>&1 | log pick
    tar czf "$OUT/pick_runs.tgz" runs/pick-*/config.json runs/pick-*/metrics.jsonl runs/pick-*/policy_*.npz 2>/dev/null
  done
  [ "${EVAL:-1}" = 1 ] && timeout 150 python3 evaluate.py runs/pick-adv-sac runs/pick-sac --adversary-from runs/pick-adv-sac \
    --episodes 100 --alphas 1.0 --out "$OUT/pick_table.json" 2>&1 | log pick
  tar czf "$OUT/pick_runs.tgz" runs/pick-*/config.json runs/pick-*/metrics.jsonl runs/pick-*/policy_*.npz 2>/dev/null
fi
if [ "$1" = pop ]; then  # one vmapped program per method, SEEDS members each
  for algo in ${ALGOS:-adv-sac sac}; do
    timeout $((TRAIN_LIMIT + 120)) python3 train.py --task DClawTurnFixed --algo $algo --alpha 0.6 --seeds ${SEEDS:-3} \
      --preset gpu --out "runs/pop-$algo" --time-limit "$TRAIN_LIMIT" 2>&1 | log pop
    tar czf "$OUT/pop_runs.tgz" runs/pop-*/config.json runs/pop-*/metrics.jsonl runs/pop-*/members 2>/dev/null
  done
fi
if [ "$1" = popeval ]; then  # every member against the first Adv-SAC member's adversary, as Table I; then exploit
  ADV=$(ls -d runs/pop-adv-sac/members/*-s0 | head -1)/policy_adversary.npz
  timeout 200 python3 evaluate.py runs/pop-adv-sac runs/pop-sac --adversary-from "$ADV" --episodes 100 \
    --alphas 0,0.5,0.8,1.0 --out "$OUT/table1_seeds.json" 2>&1 | log popeval
  timeout ${EXPLOIT_LIMIT:-240} python3 evaluate.py runs/pop-adv-sac/members/*/policy_protagonist.npz \
    runs/pop-sac/members/*/policy_protagonist.npz --sources random --alphas 0.5,0.8 --episodes 100 --exploit \
    --exploit-seeds 3 --exploit-iterations ${EXPLOIT_ITERATIONS:-8} --exploit-envs 256 --exploit-updates 256 \
    --exploit-batch 1024 --out "$OUT/exploit_seeds.json" 2>&1 | log popeval
fi
if [ "$1" = warp ]; then  # raw env steps/s of both tasks under both MJX backends, same batches, one card
  python3 -c "import warp, mujoco_warp; print('warp', warp.__version__)" 2>&1 | log warp
  for impl in jax warp; do
    timeout 200 python3 benchmarks/env_throughput.py --profiles fast --impl $impl --batch-sizes 512 1024 4096 8192 32768 \
      --steps 10 --max-seconds 20 --out "$OUT/warp_dclaw_$impl.json" 2>&1 | log warp
    timeout 150 python3 benchmarks/env_throughput.py --task DoubleArmPick --profiles fast --impl $impl \
      --batch-sizes 1024 8192 32768 --steps 10 --max-seconds 20 --out "$OUT/warp_double_arm_$impl.json" 2>&1 | log warp
  done
fi
if [ "$1" = rollout ]; then  # raw env steps/s against the training rollout (both policies acting), same batches
  timeout 280 python3 benchmarks/env_throughput.py --profiles fast --batch-sizes 1024 4096 8192 16384 32768 --steps 40 \
    --rollout --out "$OUT/rollout_dclaw.json" 2>&1 | log rollout
  timeout 280 python3 benchmarks/env_throughput.py --task DoubleArmPick --profiles fast --batch-sizes 1024 8192 32768 \
    --steps 50 --rollout --out "$OUT/rollout_double_arm.json" 2>&1 | log rollout
fi
if [ "$1" = warptrain ]; then  # training (gpu preset, a few chunks) of both tasks under both MJX backends
  for impl in jax warp; do
    timeout 200 python3 train.py --task DClawTurnFixed --algo adv-sac --preset gpu --iterations 16 --impl $impl \
      --no-save-buffer --out "runs/warp-dclaw-$impl" 2>&1 | log warptrain
    timeout 200 python3 train.py --task DoubleArmPick --algo adv-sac --preset gpu --iterations 8 --impl $impl \
      --no-save-buffer --out "runs/warp-pick-$impl" 2>&1 | log warptrain
  done
  tar czf "$OUT/warp_runs.tgz" runs/warp-*/config.json runs/warp-*/metrics.jsonl 2>/dev/null
fi
if [ "$1" = updates ]; then  # the default and fastest variants and brax: scan unroll 1 and 4, and CUDA graphs
  V="advjax advjax-fused-bf16 brax"
  for u in 1 4; do
    timeout 150 python3 benchmarks/sac_updates.py --batch-sizes 256 1024 4096 16384 --updates 200 --repeats 3 --unroll $u \
      --variants $V --out "$OUT/sac_updates_unroll$u.json" 2>&1 | log updates
  done
  # The whole update loop as CUDA graphs (XLA command buffers for while loops and conditionals), every row alike.
  XLA_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL" \
    timeout 150 python3 benchmarks/sac_updates.py --batch-sizes 256 1024 4096 16384 --updates 200 --repeats 3 \
    --variants $V --out "$OUT/sac_updates_graphs.json" 2>&1 | log updates
fi
if [ "$1" = perf ]; then
  timeout 110 python3 benchmarks/sac_updates.py --batch-sizes 256 1024 4096 16384 --updates 200 --repeats 3 \
    --out "$OUT/sac_updates.json" 2>&1 | log perf
  timeout 200 python3 benchmarks/brax_race.py --env-steps ${RACE_STEPS:-204800} --num-envs 512 --batch-size 4096 \
    --brax-epochs 4 --out "$OUT/brax_race.json" 2>&1 | log perf
  timeout 230 python3 benchmarks/population_scaling.py --preset gpu --iterations 4 --alphas 0.2,0.4,0.6,0.8 --seeds 2 \
    --out "$OUT/population.json" 2>&1 | log perf
fi
if [ "$1" = sacgap ]; then  # POP: the populations' exports; the SAC protagonists against Adv-SAC seed 0's adversary
  P=${POP:-results/dclaw_pop_contacts_h200/pop}
  ADV=$P/pop-adv-sac/members/a0.6-s0/policy_adversary.npz
  timeout 260 python3 evaluate.py $P/pop-sac --adversary-from $ADV --episodes 100 --alphas 0,0.05,0.5,0.8,1.0 \
    --out "$OUT/table1_pop_sac_gpu.json" 2>&1 | log sacgap
  timeout ${ROBEL_LIMIT:-300} python3 benchmarks/robel_table.py "$OUT/table1_pop_sac_gpu.json" --runs $P --adversary $ADV \
    --jobs ${JOBS:-12} --out "$OUT/robel_vs_mjx_sac_gpu.json" 2>&1 | log sacgap &
fi
if [ "$1" = recipe ] || [ "${2:-}" = recipe ]; then  # WAVES: variant lists split by "|", PARALLEL runs at once (1:
  # one after another; five at once on an H200 spent 127 s each compiling where one alone spent 48 s). First the
  # small-batch variants of the cpu recipe, the only recipe that has reached the bar (on a CPU: RESULTS.md)
  IFS='|' read -ra waves <<< "${WAVES:-small64-b128 small256-b128 cpu-recipe small64|base lr1e-3 ln c51 interleaved|envs1024 envs8192 batch16k wide simultaneous}"
  i=0
  for wave in "${waves[@]}"; do
    i=$((i + 1))
    python3 benchmarks/time_to_target.py --variants $wave --parallel ${PARALLEL:-1} --time-limit "$TRAIN_LIMIT" \
      --kill-after ${KILL_AFTER:-90} --out "$OUT/recipe_wave$i" 2>&1 | log recipe
  done
fi
if [ "$1" = ttt ] || [ "${2:-}" = ttt ]; then  # one run at a time, cold compilation cache each
  for what in "single:${RECIPE:-base}:1:${TTT_LIMIT:-150}" "pop:${RECIPE:-base}:5:${POP_LIMIT:-170}" "gpu:gpu:1:${GPU_LIMIT:-150}" \
      "pick:pick:1:${PICK_LIMIT:-0}"; do  # the last: DoubleArmPick Adv-SAC, gpu preset, to 50 % against its adversary
    IFS=: read -r tag variant seeds limit <<< "$what"
    extra=${EXTRA:-}; pick="--variants $variant"
    case $variant in gpu|pick) extra="" ;; *) [ -n "${BEST_OF:-}" ] && pick="--best-of $BEST_OF" ;; esac
    [ "$limit" = 0 ] && continue
    python3 benchmarks/time_to_target.py $pick --extra "$extra" --seeds $seeds --time-limit $limit \
      --kill-after 60 --out "$OUT/ttt_$tag" 2>&1 | log ttt
  done
fi
if [ "$1" = seeds ] || [ "${2:-}" = seeds ]; then  # equal budgets: SEEDS-member populations of PRESET (+EXTRA), Table I
  for algo in ${ALGOS:-adv-sac sac}; do
    timeout $((TRAIN_LIMIT + 120)) python3 train.py --task DClawTurnFixed --algo $algo --alpha 0.6 --seeds ${SEEDS:-5} \
      --preset ${PRESET:-rapid} ${EXTRA:-} --no-save-buffer --out "runs/seeds-$algo" --time-limit "$TRAIN_LIMIT" 2>&1 | log seeds
    tar czf "$OUT/seeds_runs.tgz" runs/seeds-*/config.json runs/seeds-*/metrics.jsonl runs/seeds-*/members 2>/dev/null
  done
  # each Adv-SAC protagonist against its own adversary; then every protagonist against Adv-SAC seed 0's (SAC's "other method")
  timeout 200 python3 evaluate.py runs/seeds-adv-sac runs/seeds-sac --episodes 100 --alphas 0,0.05,0.5,0.8,1.0 \
    --out "$OUT/table1_own.json" 2>&1 | log seeds
  ADV=$(ls -d runs/seeds-adv-sac/members/*-s0 | head -1)/policy_adversary.npz
  timeout 200 python3 evaluate.py runs/seeds-adv-sac runs/seeds-sac --adversary-from "$ADV" --episodes 100 \
    --sources adversary --alphas 0.5,0.8,1.0 --out "$OUT/table1_common.json" 2>&1 | log seeds
fi
if [ "$1" = contacts ] || [ "${2:-}" = contacts ]; then  # raw D'Claw env steps/s: the 12-pair model (a HEAD tree in .prev) against the new pairs
  for b in ${BATCHES:-8192 1024 32768}; do
    (cd .prev && timeout 120 python3 benchmarks/env_throughput.py --profiles fast --batch-sizes $b --steps 10 \
      --out "$OUT/contacts_old_$b.json") 2>&1 | log contacts
    timeout 300 python3 benchmarks/env_throughput.py --profiles ${VARIANTS:-fast} --batch-sizes $b --steps 10 \
      --max-seconds 20 --out "$OUT/contacts_new_$b.json" 2>&1 | log contacts
  done
fi
wait
