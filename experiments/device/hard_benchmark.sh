#!/usr/bin/env bash
# ObjectNav-Hard on the GPU machine (issue 49): env speed on hard houses beside the easy ones,
# a pool of hard train houses and its memory, and the baseline table on hard val episodes.
# Usage, from the project root on that machine (each part fits one device call of 10 minutes):
#   PARTS="speed pool" bash experiments/device/hard_benchmark.sh                    # about 6 min
#   PARTS=eval AGENTS="fbe_paper random_sample_paper" bash experiments/device/hard_benchmark.sh   # about 5 min
#   PARTS=eval AGENTS="fbe random_sample" bash experiments/device/hard_benchmark.sh               # about 5 min
#   PARTS=easy bash experiments/device/hard_benchmark.sh      # the easy split's rows beside them, about 4 min
# then, here, over the run directories of both eval calls (tarballs unpacked side by side):
#   python experiments/compare.py runs/fbe_paper_persistent runs/fbe_paper_oracle runs/random_sample_paper_persistent ...
# Parts: speed (experiments/benchmark.py --suite=env --env-presets=easy,hard at 128x128, batch
# 4096), pool (experiments/benchmarks/hard_pool.py: POOL_SCENES=1000 hard train houses built with
# WORKERS=16 processes, then stacked on the card), eval (VAL_SCENES=20 hard val scenes, an episode
# file of EPISODES=2000, then eval_objectnav.py for each of AGENTS x SEGMENTERS (default oracle
# persistent), or for each AGENT:SEGMENTER of EVAL_RUNS when it is set, at RES=128x128 in batches of BATCH=1000, PARALLEL=2 runs at a time on the card, and
# compare.py over this call's runs), easy (the default val houses and the 500 episodes of
# docs/results/baselines/val_episodes.npz for each AGENT:SEGMENTER of EASY_RUNS). Everything lands in $OUT/hard_benchmark.tar.gz (re-packed
# after each step, so a cut-off call still returns what ran); the tables also go to stdout.
# Toy size on a CPU: JAX_PLATFORMS=cpu NO_WHEELS=1 POOL_SCENES=2 WORKERS=2 VAL_SCENES=2 EPISODES=4 BATCH=4 \
#   RES=16x16 MAX_STEPS=20 SPEED_ARGS="--env-batches=4 --env-res=16x16 --env-steps=2 --env-scenes=2 --min-time=0" \
#   OUT=/tmp/hb bash experiments/device/hard_benchmark.sh
set -uo pipefail
out=${OUT:-hard_out}
work=/tmp/hard_benchmark
pack_name=hard_benchmark pack_files=(-name '*.json' -o -name '*.log' -o -name '*.md' -o -name 'episodes.npz' -o -name 'episodes_*.npz')  # pack and step: setup.sh
source experiments/device/setup.sh
PY=${PY:-python3}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$work/gpu.log" 2>&1 || true
for part in ${PARTS:-speed pool eval}; do
  case $part in
    speed)
      step env_speed 300 $PY experiments/benchmark.py --suite=env --env-presets=easy,hard \
        ${SPEED_ARGS:---env-batches=4096 --env-res=128x128} --json="$work/env_speed.json" ;;
    pool)
      step hard_pool 420 $PY experiments/benchmarks/hard_pool.py --scenes="${POOL_SCENES:-1000}" \
        --workers="${WORKERS:-16}" --json="$work/hard_pool.json" ;;
    eval)
      scenes=$work/hard_val
      episodes=$scenes/episodes_${EPISODES:-2000}.npz
      scenes_once "$scenes" 240 --preset=hard --split=val --num="${VAL_SCENES:-20}" --workers="${WORKERS:-16}"
      [ -f "$episodes" ] || step episodes 240 $PY experiments/analysis/episode_stats.py --scenes="$scenes" \
        --episodes="${EPISODES:-2000}" --episode-file="$episodes" --json="$work/episode_stats.json"
      runs=()
      pids=()
      eval_runs=${EVAL_RUNS:-}
      if [ -z "$eval_runs" ]; then
        for agent in ${AGENTS:-fbe_paper random_sample_paper fbe random_sample}; do
          for seg in ${SEGMENTERS:-oracle persistent}; do eval_runs+=" $agent:$seg"; done
        done
      fi
      for run in $eval_runs; do
          agent=${run%%:*}; seg=${run##*:}
          name=${agent}_${seg}
          runs+=("$work/runs/$name")
          timeout "${RUN_TIMEOUT:-480}" $PY experiments/eval_objectnav.py --agent="$agent" --segmenter="$seg" \
            --scenes="$scenes" --episodes="${EPISODES:-2000}" --episode-file="$episodes" --res="${RES:-128x128}" \
            --batch="${BATCH:-1000}" --max-steps="${MAX_STEPS:-500}" --no-video --plots=0 --out="$work/runs/$name" \
            > "$work/$name.log" 2>&1 &
          pids+=($!)
          if [ ${#pids[@]} -ge "${PARALLEL:-2}" ]; then wait "${pids[@]}"; pids=(); pack; fi
      done
      [ ${#pids[@]} -gt 0 ] && wait "${pids[@]}"
      for name in "${runs[@]}"; do
        echo "=== $(basename "$name") ==="; grep -v -e 'Failed to import' -e 'batch/s]' "$work/$(basename "$name").log" | tail -4
      done
      compare_finished compare "$work/compare.json" "${runs[@]}"
      ;;
    easy)  # the easy split's 500 saved episodes with the agents and segmenters of EASY_RUNS
      scenes=$work/easy_val
      scenes_once "$scenes" 240 --split=val
      runs=()
      pids=()
      for name in ${EASY_RUNS:-fbe_paper:oracle fbe_paper:noisy fbe_paper:persistent random_sample_paper:oracle \
                  random_sample_paper:noisy random_sample_paper:persistent fbe:persistent random_sample:persistent}; do
        agent=${name%%:*}; seg=${name##*:}
        runs+=("$work/easy_runs/${agent}_${seg}")
        timeout "${RUN_TIMEOUT:-480}" $PY experiments/eval_objectnav.py --agent="$agent" --segmenter="$seg" \
          --scenes="$scenes" --episodes="${EASY_EPISODES:-500}" --episode-file=docs/results/baselines/val_episodes.npz \
          --res="${RES:-128x128}" --batch="${EASY_BATCH:-500}" --max-steps="${MAX_STEPS:-500}" --no-video --plots=0 \
          --out="$work/easy_runs/${agent}_${seg}" > "$work/easy_${agent}_${seg}.log" 2>&1 &
        pids+=($!)
        if [ ${#pids[@]} -ge "${PARALLEL:-2}" ]; then wait "${pids[@]}"; pids=(); pack; fi
      done
      [ ${#pids[@]} -gt 0 ] && wait "${pids[@]}"
      compare_finished easy_compare "$work/easy_compare.json" "${runs[@]}"
      ;;
    *) echo "unknown part $part (speed, pool, eval, easy)"; exit 2 ;;
  esac
done
pack
ls -la "$out"
