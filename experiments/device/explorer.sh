#!/usr/bin/env bash
# The dual-thinking explorer on the GPU machine (issue 54): PPO training on hard train houses with
# both maps (env frames/s measured), then the explorer agent on the saved hard val episodes with the
# persistent segmenter, paired with the saved fbe_paper and fbe runs of them (compare.py --common,
# 95% bootstrap intervals).
# Usage, from the project root on that machine (each part fits one device call of 10 minutes; both
# in one call with a shorter TRAIN_SECONDS and EPISODES=1000):
#   PARTS=train bash experiments/device/explorer.sh     # scenes (under a minute) + TRAIN_SECONDS=420 of training
#   PARTS=eval bash experiments/device/explorer.sh      # val scenes, the explorer on 2,000 episodes, compare
# Parts: train (TRAIN_SCENES=25 hard train houses by make_scenes.py with WORKERS=16 processes, then
# train_explorer.py in $work/explorer with ENVS=128 envs, ROLLOUT=16 decisions an update, UPDATES=200
# at most, stopped by timeout after TRAIN_SECONDS; the checkpoint every CKPT=5 updates is what eval
# uses; TRAIN_ARGS adds --config.x=v overrides; curves.png drawn after), eval (VAL_SCENES=20 hard val
# houses, the first EPISODES=2000 of EPISODE_FILE (default: setup.sh's HARD_VAL_EPISODES), eval_objectnav.py
# for each of AGENTS (default explorer) with the persistent segmenter at RES=128x128 in batches of
# BATCH=1000, then compare.py --common with HARD_BASELINES first). Env frames/s of training:
# decisions/s (perf/steps_per_sec) x env steps per decision (episode/steps / episode/length), median
# over the updates after the first (which compiles), in $work/train_speed.json. Everything lands in
# $OUT/explorer.tar.gz (re-packed after each step); the tables also go to stdout. Train also writes the
# run's config and last checkpoint to $OUT/explorer_ckpt.tar.gz.part-*; eval on a fresh machine unpacks
# $IN/explorer_ckpt.tar.gz or its .part-* (carried) when $work/explorer is missing, and train resumes
# from it (a full checkpoint; the trainer refuses a changed config: set WORK and ROLLOUT to the run's,
# e.g. WORK=/tmp/objectnav_device ROLLOUT=8 for objectnav.sh's explorer).
# Toy size on a CPU: JAX_PLATFORMS=cpu NO_WHEELS=1 TRAIN_SCENES=1 VAL_SCENES=1 WORKERS=1 EPISODES=2 BATCH=2 \
#   RES=16x16 MAX_STEPS=12 ENVS=4 ROLLOUT=2 UPDATES=2 CKPT=1 TRAIN_SECONDS=900 TRAIN_ARGS="--preset=tiny" \
#   EPISODE_FILE=/tmp/ex_episodes.npz HARD_BASELINES= OUT=/tmp/ex_out bash experiments/device/explorer.sh
set -uo pipefail
out=${OUT:-explorer_out}
work=${WORK:-/tmp/explorer_device}
pack_name=explorer pack_files=(-name '*.json' -o -name '*.jsonl' -o -name '*.log' -o -name '*.png' -o -name 'episodes.npz')  # pack and step: setup.sh
source experiments/device/setup.sh
PY=${PY:-python3}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$work/gpu.log" 2>&1 || true
res=${RES:-128x128}
for part in ${PARTS:-train eval}; do
  case $part in
    train)
      scenes_once "$work/hard_train" 300 --preset=hard --split=train --num="${TRAIN_SCENES:-25}" --workers="${WORKERS:-16}"
      unpack_run "$work/explorer"     # a carried run goes on from its checkpoint (the same config, more updates)
      step train "${TRAIN_SECONDS:-420}" $PY experiments/train_explorer.py --workdir="$work/explorer" ${TRAIN_ARGS:-} \
        --config.env.scenes="$work/hard_train" --config.env.height="${res%x*}" --config.env.width="${res#*x}" \
        --config.env.max_steps="${MAX_STEPS:-500}" --config.ppo.num_envs="${ENVS:-128}" \
        --config.ppo.rollout_length="${ROLLOUT:-16}" --config.ppo.num_updates="${UPDATES:-200}" \
        --config.run.checkpoint_every="${CKPT:-5}" --config.run.progress_bar=False
      train_speed "$work/explorer"
      $PY experiments/plot_training.py "$work/explorer" > /dev/null 2>&1 || true   # the timeout cut the launcher's own
      pack_run "$work/explorer"
      pack ;;
    eval)
      scenes=$work/hard_val
      unpack_run "$work/explorer"
      scenes_once "$scenes" 240 --preset=hard --split=val --num="${VAL_SCENES:-20}" --workers="${WORKERS:-16}"
      runs=()
      for agent in ${AGENTS:-explorer}; do
        name=${agent}_persistent
        option=()
        [ "$agent" = explorer ] && option=(--agent-option=checkpoint="$work/explorer")
        step "$name" "${RUN_TIMEOUT:-360}" $PY experiments/eval_objectnav.py --agent="$agent" "${option[@]}" \
          --segmenter=persistent --scenes="$scenes" --episodes="${EPISODES:-2000}" \
          --episode-file="${EPISODE_FILE:-$HARD_VAL_EPISODES}" --res="$res" --batch="${BATCH:-1000}" \
          --max-steps="${MAX_STEPS:-500}" --no-video --plots=0 --out="$work/runs/$name" --overwrite
        runs+=("$work/runs/$name")
      done
      # shellcheck disable=SC2086
      compare_finished compare "$work/compare.json" --common $HARD_BASELINES "${runs[@]}"
      ;;
    *) echo "unknown part $part (train, eval)"; exit 2 ;;
  esac
done
pack
ls -la "$out"
