#!/usr/bin/env bash
# The full ECL ObjectNav agent on the GPU machine (issue 55): the explorer and the discriminator's
# threshold policy trained by PPO on hard train houses (env frames/s of each), then ecl on the saved
# hard val episodes with the persistent segmenter, paired with the saved fbe_paper and fbe runs of
# them, and Table VII's evaluation-only ablations of ecl (Recog-3D, Proposal-2D, Guid-F, Guid-G
# removed in turn), by compare.py --common.
# Usage, from the project root on that machine (each part fits one device call of 10 minutes):
#   PARTS=train bash experiments/device/objectnav.sh    # scenes (under a minute), explorer, discriminator
#   PARTS=eval bash experiments/device/objectnav.sh     # val scenes, ecl on 2,000 episodes, compare
#   PARTS=ablate bash experiments/device/objectnav.sh   # the four ablation rows of ecl, compare with all
#   PARTS=runs RUNS="ecl_learned:learned: ecl_learned_no_recog3d:learned:use_recog3d=False" \
#     SEGMENTER_CHECKPOINT=/tmp/learned_segmenter/ft/hard bash ...  # named ecl variants
#   PARTS=rewards REWARD_ROWS=no_rd EXPLORER_SECONDS=290 bash ...   # Table VII's R_d row (one row a call)
#   PARTS=runs ECL_CHECKPOINT=demo/ecl_objectnav ECL_EXPLORER=demo/ecl_explorer RUNS=... bash ...  # no carry
#   PARTS=eval EPISODES=2000 bash ...; PARTS=ablate EPISODES=1000 bash ...   # both in one call: ecl on
#     2,000 episodes (compare_eval.json), the ablations on the first 1,000 (compare_ablate.json)
# Parts: train (TRAIN_SCENES=25 hard train houses by make_scenes.py with WORKERS=16 processes; the
# explorer by train_explorer.py in $work/explorer for EXPLORER_SECONDS=150, unless EXPLORER_RUN names
# a finished one (e.g. explorer.sh's /tmp/explorer_device/explorer); the discriminator by
# train_objectnav.py in $work/objectnav for DISC_SECONDS=240, both with ENVS=128 envs, ROLLOUT=8
# decisions an update, UPDATES=200 at most, a checkpoint every CKPT=5 updates, stopped by timeout;
# TRAIN_ARGS adds flags to both (e.g. --preset=tiny), DISC_ARGS to the discriminator's alone (e.g.
# --pretrained=DIR for ECL's encoders); each run's curves.png, and its last checkpoint in
# $OUT/<run>_ckpt.tar.gz.part-*), eval (VAL_SCENES=20 hard val houses, the first EPISODES=2000 of
# EPISODE_FILE (default: setup.sh's HARD_VAL_EPISODES), eval_objectnav.py for ecl (and
# BASELINE_AGENTS, none by default: the saved runs serve) with the persistent segmenter at
# RES=128x128 in batches of BATCH=500, then compare.py --common with HARD_BASELINES first), ablate
# (ecl with use_recog3d, use_proposal2d, use_frontiers, use_guides off in turn; R_d and R_n need
# retraining the explorer: rewards), rewards (for each of REWARD_ROWS, default "no_rd no_rn", the
# explorer trained anew on the hard train houses for EXPLORER_SECONDS without R_d
# (explorer.use_progress=False) or R_n (explorer.use_novelty=False), its run returned as
# ecl_explorer_<row>_ckpt.tar.gz.part-*, then ecl with it and the trained threshold policy on the
# val episodes; compare_rewards.json), runs (the ecl variants of RUNS, each NAME:SEGMENTER:OPTIONS
# with OPTIONS the agent options joined by commas; a learned segmenter reads SEGMENTER_CHECKPOINT, a
# fine-tuning run's folder or learned_segmenter.sh's detector_<split>.tar.gz (carried); at
# most PARALLEL=1 play at once, each cut at RUN_TIMEOUT: two side by side on one card each compiled and
# played about half as fast (docs/notes/learned_segmenter.md); compare_runs.json). Every eval step is cut
# at RUN_TIMEOUT=400 s: ecl on 2,000 episodes at BATCH=1000 takes about 200 s on an H100 (57 s compiling,
# 126 s playing, the rest starting up), so give it at least 260; a run cut off keeps its finished batches
# (eval_objectnav.py's partial save). On a fresh machine
# eval, ablate and runs unpack the runs from $IN/<run>_ckpt.tar.gz or its .part-* (carried). Env
# frames/s of training: decisions/s x env steps per decision, median over the updates after the first,
# in $work/train_speed.json. Everything lands in $OUT/objectnav.tar.gz (re-packed after each step);
# the tables also go to stdout.
# Toy size on a CPU: JAX_PLATFORMS=cpu NO_WHEELS=1 TRAIN_SCENES=1 VAL_SCENES=1 WORKERS=1 EPISODES=2 BATCH=2 \
#   RES=16x16 MAX_STEPS=12 ENVS=4 ROLLOUT=2 UPDATES=2 CKPT=1 EXPLORER_SECONDS=900 DISC_SECONDS=900 \
#   TRAIN_ARGS="--preset=tiny" EPISODE_FILE=/tmp/on_episodes.npz HARD_BASELINES= BASELINE_AGENTS=fbe_paper \
#   OUT=/tmp/on_out PARTS="train eval ablate" bash experiments/device/objectnav.sh
set -uo pipefail
out=${OUT:-objectnav_out}
work=${WORK:-/tmp/objectnav_device}
pack_name=objectnav pack_files=(-name '*.json' -o -name '*.jsonl' -o -name '*.log' -o -name '*.png' -o -name 'episodes.npz')  # pack and step: setup.sh
source experiments/device/setup.sh
PY=${PY:-python3}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$work/gpu.log" 2>&1 || true
res=${RES:-128x128}
explorer_run=${EXPLORER_RUN:-$work/explorer}
common=(--config.env.scenes="$work/hard_train" --config.env.height="${res%x*}" --config.env.width="${res#*x}"
        --config.env.max_steps="${MAX_STEPS:-500}" --config.ppo.num_envs="${ENVS:-128}"
        --config.ppo.rollout_length="${ROLLOUT:-8}" --config.ppo.num_updates="${UPDATES:-200}"
        --config.run.checkpoint_every="${CKPT:-5}" --config.run.progress_bar=False)
evaluate() {  # NAME AGENT OPTIONS...: one agent on the val episodes, its run added to $work/runs (the
  # persistent segmenter unless OPTIONS name another)
  local name=$1 agent=$2; shift 2
  local scenes=$work/hard_val
  step "$name" "${RUN_TIMEOUT:-400}" $PY experiments/eval_objectnav.py --agent="$agent" --segmenter=persistent "$@" \
    --scenes="$scenes" --episodes="${EPISODES:-2000}" \
    --episode-file="${EPISODE_FILE:-$HARD_VAL_EPISODES}" --res="$res" --batch="${BATCH:-500}" \
    --max-steps="${MAX_STEPS:-500}" --no-video --plots=0 \
    --out="$work/runs/$name" --overwrite
}
compare() {  # PART [NAME...]: the saved baselines first, then this call's runs (compare.py --common), into
  # $work/compare_PART.json (eval's over its episodes, ablate's over its own, which may be fewer)
  local part=$1 runs=() name; shift
  local names=("$@"); [ $# -gt 0 ] || names=(ecl_no_recog3d ecl_no_proposal2d ecl_no_guid_f ecl_no_guid_g)
  for name in fbe_paper fbe ecl "${names[@]}"; do runs+=("$work/runs/$name"); done
  # shellcheck disable=SC2086
  compare_finished "compare_$part" "$work/compare_$part.json" --common $HARD_BASELINES "${runs[@]}"
}
# ECL_CHECKPOINT and ECL_EXPLORER: other checkpoints for eval, ablate and runs, e.g. the repository's
# half-precision copies of the H100 runs (demo/ecl_objectnav, demo/ecl_explorer), which need no carry
ecl=(--agent-option=checkpoint="${ECL_CHECKPOINT:-$work/objectnav}")
[ -n "${ECL_EXPLORER:-}" ] && ecl+=(--agent-option=explorer="$ECL_EXPLORER")
for part in ${PARTS:-train eval ablate}; do
  case $part in
    train)
      scenes_once "$work/hard_train" 300 --preset=hard --split=train --num="${TRAIN_SCENES:-25}" --workers="${WORKERS:-16}"
      unpack_run "$explorer_run"
      [ -n "${EXPLORER_RUN:-}" ] || step train_explorer "${EXPLORER_SECONDS:-150}" $PY experiments/train_explorer.py \
        --workdir="$explorer_run" ${TRAIN_ARGS:-} "${common[@]}"
      step train_objectnav "${DISC_SECONDS:-240}" $PY experiments/train_objectnav.py --workdir="$work/objectnav" \
        --explorer-run="$explorer_run" ${TRAIN_ARGS:-} ${DISC_ARGS:-} "${common[@]}"
      train_speed "$explorer_run" "$work/objectnav"
      for run in "$explorer_run" "$work/objectnav"; do
        $PY experiments/plot_training.py "$run" > /dev/null 2>&1 || true   # a run cut by its step's timeout
        pack_run "$run"
      done
      pack ;;
    eval)
      scenes_once "$work/hard_val" 240 --preset=hard --split=val --num="${VAL_SCENES:-20}" --workers="${WORKERS:-16}"
      unpack_run "$explorer_run"; unpack_run "$work/objectnav"
      for agent in ${BASELINE_AGENTS:-}; do evaluate "$agent" "$agent"; done
      evaluate ecl ecl "${ecl[@]}"
      compare eval ;;
    ablate)
      scenes_once "$work/hard_val" 240 --preset=hard --split=val --num="${VAL_SCENES:-20}" --workers="${WORKERS:-16}"
      unpack_run "$explorer_run"; unpack_run "$work/objectnav"
      evaluate ecl_no_recog3d ecl "${ecl[@]}" --agent-option=use_recog3d=False
      evaluate ecl_no_proposal2d ecl "${ecl[@]}" --agent-option=use_proposal2d=False
      evaluate ecl_no_guid_f ecl "${ecl[@]}" --agent-option=use_frontiers=False
      evaluate ecl_no_guid_g ecl "${ecl[@]}" --agent-option=use_guides=False
      compare ablate ;;
    rewards)
      scenes_once "$work/hard_train" 300 --preset=hard --split=train --num="${TRAIN_SCENES:-25}" --workers="${WORKERS:-16}"
      scenes_once "$work/hard_val" 240 --preset=hard --split=val --num="${VAL_SCENES:-20}" --workers="${WORKERS:-16}"
      unpack_run "$explorer_run"; unpack_run "$work/objectnav"
      names=()
      for row in ${REWARD_ROWS:-no_rd no_rn}; do
        case $row in
          no_rd) without=--config.explorer.use_progress=False ;;
          no_rn) without=--config.explorer.use_novelty=False ;;
          *) echo "unknown reward row $row (no_rd, no_rn)"; exit 2 ;;
        esac
        run_dir=$work/ecl_explorer_$row
        unpack_run "$run_dir"
        # shellcheck disable=SC2086
        step "train_explorer_$row" "${EXPLORER_SECONDS:-150}" $PY experiments/train_explorer.py --workdir="$run_dir" \
          $without ${TRAIN_ARGS:-} "${common[@]}"
        $PY experiments/plot_training.py "$run_dir" > /dev/null 2>&1 || true
        pack_run "$run_dir"
        evaluate "ecl_$row" ecl "${ecl[@]}" --agent-option=explorer="$run_dir"
        names+=("ecl_$row")
      done
      train_speed "$work"/ecl_explorer_*
      compare rewards "${names[@]}" ;;
    runs)
      scenes_once "$work/hard_val" 240 --preset=hard --split=val --num="${VAL_SCENES:-20}" --workers="${WORKERS:-16}"
      unpack_run "$explorer_run"; unpack_run "$work/objectnav"
      names=() playing=0
      if [[ ${SEGMENTER_CHECKPOINT:-} == *.tar.gz ]]; then  # learned_segmenter.sh's detector_<split>.tar.gz
        mkdir -p "$work/segmenter" && tar -xzf "$SEGMENTER_CHECKPOINT" -C "$work/segmenter" || exit 1
        SEGMENTER_CHECKPOINT=$(dirname "$(find "$work/segmenter" -name detector.json | head -1)")
      fi
      for run in ${RUNS:?PARTS=runs needs RUNS=\"NAME:SEGMENTER:OPTIONS ...\"}; do
        IFS=: read -r name seg options <<< "$run"
        flags=(--segmenter="$seg"); [ "$seg" = learned ] && flags+=(--segmenter-checkpoint="${SEGMENTER_CHECKPOINT:?a learned segmenter needs SEGMENTER_CHECKPOINT}")
        IFS=, read -ra list <<< "$options"
        for option in "${list[@]}"; do flags+=(--agent-option="$option"); done
        [ "$playing" -ge "${PARALLEL:-1}" ] && { wait -n; playing=$((playing - 1)); }
        evaluate "$name" ecl "${ecl[@]}" "${flags[@]}" & playing=$((playing + 1))
        names+=("$name")
      done
      wait
      compare runs "${names[@]}" ;;
    *) echo "unknown part $part (train, eval, ablate, rewards, runs)"; exit 2 ;;
  esac
done
pack
ls -la "$out"
