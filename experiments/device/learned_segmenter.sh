#!/usr/bin/env bash
# The learned segmenter on the ObjectNav splits, in one device call (issues 49 and 50): a detector
# fine-tuned from ECL's F_theta for each split's style (frames by the E2-CL policy in the easy
# training houses, and in hard training houses with the world-fixed texture), its pixel accuracy
# and recall at 1, 2 and 4 m beside the persistent segmenter's on the same frames, and the
# paper's and the tuned FBE with it on the saved val episodes (2,000 hard, 500 easy).
# Usage, from the project root on that machine, with the frames policy of a pretraining call
# (recognition.sh STAGES=pretrain ROWS=ecl: policy_s0.tar.gz.part-*) in $IN (carried):
#   IN=recog_in bash experiments/device/learned_segmenter.sh
# Environment: SPLITS (easy hard), AGENTS (fbe_paper fbe), EXTRA_RUNS (AGENT:SEGMENTER... more hard
# val runs played beside the fine-tuning, e.g. random_sample:persistent), FRAMES_ARGS (collect_frames.py
# flags, default --envs=256 --steps=400 --stride=4), FT_ARGS (more finetune_recognition.py flags),
# STATS_ARGS (segmenter_stats.py flags, default --split=val --houses=4 --frames=128 --res=128x128), RES, BATCH,
# HARD_TRAIN (hard training houses for the frames, default 25), DEADLINE (default 520 s, which leaves
# the wheels' installation room in a call of 600).
# Everything small lands in $OUT/learned_segmenter.tar.gz (re-packed after each step), each
# detector in half precision in $OUT/detector_<split>.tar.gz (objectnav.sh's SEGMENTER_CHECKPOINT
# takes it); the tables go to stdout.
# Toy size on a CPU: JAX_PLATFORMS=cpu NO_WHEELS=1 HARD_BASELINES= EASY_BASELINES= HARD_VAL_EPISODES=/tmp/ls_episodes.npz IN=recog_in HARD_TRAIN=2 VAL_SCENES=2 RES=16x16 BATCH=4 \
#   EPISODES_HARD=4 EPISODES_EASY=4 MAX_STEPS=10 FRAMES_ARGS="--envs=4 --steps=8 --stride=4" \
#   FT_ARGS="--preset=tiny --config.backbone.width=32 --config.backbone.num_groups=32 --config.backbone.stage_sizes=()" \
#   STATS_ARGS="--houses=1 --frames=4 --res=16x16" OUT=/tmp/ls bash experiments/device/learned_segmenter.sh
set -uo pipefail
out=${OUT:-learned_out}
work=${WORK:-/tmp/learned_segmenter}
pack_name=learned_segmenter pack_files=(-name '*.json' -o -name '*.log' -o -name '*.md' -o -name '*.png' -o -name 'episodes.npz')
source experiments/device/setup.sh
PY=${PY:-python3}
IN=${IN:-recog_in}
DEADLINE=${DEADLINE:-520}
RES=${RES:-128x128}
start=$(date +%s)
left() { echo $(( DEADLINE - ($(date +%s) - start) )); }
bg() {  # bg GROUP NAME COMMAND...: in the background, its pid added to the array GROUP, its log in
  # $work/NAME.log, cut at the deadline
  local -n group=$1
  local name=$2; shift 2
  echo "=== $name started ($(( $(date +%s) - start )) s)"
  timeout "$(left)" "$@" > "$work/$name.log" 2>&1 &
  group+=($!)
}
join() { local -n group=$1; [ ${#group[@]} -gt 0 ] && wait "${group[@]}"; group=(); }  # join GROUP
frames=() tunes=() stats=() evals=()
summary() {  # the last lines of each named log
  for name in "$@"; do echo "=== $name"; grep -v -e 'Failed to import' -e 'it/s]' -e 'batch/s]' "$work/$name.log" | tail -"${TAIL:-4}"; done
}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$work/gpu.log" 2>&1 || true
mkdir -p "$work/in" "$work/frames" "$work/ft" "$work/runs"
for first in "$IN"/policy_s0.tar.gz.part-aa; do [ -e "$first" ] && cat "${first%.part-aa}".part-* | tar -xzf - -C "$work/in"; done
policy=$work/in/policy_s0/e2cl
[ -d "$policy/checkpoints" ] || { echo "no frames policy in $IN (policy_s0.tar.gz.part-*: recognition.sh STAGES=pretrain ROWS=ecl)"; exit 2; }

# Scenes: hard training houses for the frames, the hard and easy val houses of the saved episodes.
scenes() {  # NAME FLAGS...: make_scenes.py into $work/NAME unless a warm machine already has it
  local name=$1; shift
  [ -f "$work/$name/pool.json" ] || $PY experiments/make_scenes.py "$@" --out="$work/$name" --no-previews --overwrite
}
export -f scenes; export PY work
step scenes 120 bash -c "scenes hard_train --preset=hard --split=train --num=${HARD_TRAIN:-25} --workers=8 &
  scenes hard_val --preset=hard --split=val --num=${VAL_SCENES:-20} --workers=8 & scenes easy_val --split=val & wait"
hard_eval() {  # hard_eval AGENT SEGMENTER [FLAGS...]: the saved hard val episodes
  local agent=$1 seg=$2; shift 2
  bg evals "hard_${agent}_$seg" $PY experiments/eval_objectnav.py --agent="$agent" --segmenter="$seg" "$@" \
    --scenes="$work/hard_val" --episodes="${EPISODES_HARD:-2000}" --episode-file="$HARD_VAL_EPISODES" \
    --res="$RES" --batch="${BATCH:-1000}" --max-steps="${MAX_STEPS:-500}" --no-video --plots=0 --out="$work/runs/hard_${agent}_$seg"
}
for run in ${EXTRA_RUNS:-}; do hard_eval "${run%%:*}" "${run##*:}"; done

# Frames and fine-tuning, one detector per split style, both at once on the card.
SPLITS=${SPLITS:-easy hard}
for split in $SPLITS; do
  if [ "$split" = easy ]; then where=(--split=train); else where=(--scenes="$work/hard_train" --config.env.texture_cell=0.5); fi
  [ -f "$work/frames/$split.npz" ] && continue
  # shellcheck disable=SC2086
  bg frames "frames_$split" $PY experiments/collect_frames.py --policy="e2cl:$policy" "${where[@]}" --seed=0 \
    ${FRAMES_ARGS:---envs=256 --steps=400 --stride=4} --out="$work/frames/$split.npz"
done
join frames; TAIL=2 summary $(for s in $SPLITS; do echo "frames_$s"; done); pack
for split in $SPLITS; do
  [ -d "$work/ft/$split/detector" ] && continue
  # shellcheck disable=SC2086
  bg tunes "finetune_$split" $PY experiments/finetune_recognition.py --backbone="ecl:$policy" --frames="$work/frames/$split.npz" \
    --out="$work/ft/$split" --overwrite --config.seed=0 --config.run.progress_bar=False ${FT_ARGS:-}
done
join tunes; TAIL=3 summary $(for s in $SPLITS; do echo "finetune_$s"; done); pack
for split in $SPLITS; do  # one file each, in half precision: a later call carries it beside .whl and objnav_in
  [ -d "$work/ft/$split/detector" ] && $PY experiments/export_params.py "$work/ft/$split" "$work/ft16/$split" \
    --dtype=float16 --overwrite && tar -czf "$out/detector_$split.tar.gz" -C "$work/ft16" "$split"
done

# The agents with each split's detector, and the segmenters' pixel figures on the same frames.
for split in $SPLITS; do
  [ -d "$work/ft/$split/detector" ] || { echo "no $split detector"; continue; }
  preset=$([ "$split" = hard ] && echo hard || echo easy)
  for seg in learned persistent; do
    ckpt=(); [ "$seg" = learned ] && ckpt=(--checkpoint="$work/ft/$split")
    # shellcheck disable=SC2086
    bg stats "stats_${split}_$seg" $PY experiments/analysis/segmenter_stats.py --segmenter="$seg" "${ckpt[@]}" --preset="$preset" \
      ${STATS_ARGS:---split=val --houses=4 --frames=128 --res=128x128} --json="$work/stats_${split}_$seg.json"
  done
done
if [[ " $SPLITS " == *" hard "* ]] && [ -d "$work/ft/hard/detector" ]; then
  for agent in ${AGENTS:-fbe_paper fbe}; do hard_eval "$agent" learned --segmenter-checkpoint="$work/ft/hard"; done
fi
join stats; TAIL=30 summary $(for s in $SPLITS; do echo "stats_${s}_learned stats_${s}_persistent"; done); pack
join evals
if [[ " $SPLITS " == *" easy "* ]] && [ -d "$work/ft/easy/detector" ]; then
  for agent in ${AGENTS:-fbe_paper fbe}; do
    bg evals "easy_${agent}_learned" $PY experiments/eval_objectnav.py --agent="$agent" --segmenter=learned \
      --segmenter-checkpoint="$work/ft/easy" --scenes="$work/easy_val" --episodes="${EPISODES_EASY:-500}" \
      --episode-file=docs/results/baselines/val_episodes.npz --res="$RES" --batch="${EPISODES_EASY:-500}" \
      --max-steps="${MAX_STEPS:-500}" --no-video --plots=0 --out="$work/runs/easy_${agent}_learned"
  done
  join evals
fi
summary $(cd "$work/runs" && ls)
# each split's runs share their episodes; the saved persistent baselines first, for the paired rows
# shellcheck disable=SC2086
compare_finished compare_hard "$work/compare_hard.json" --common $HARD_BASELINES "$work"/runs/hard_*
# shellcheck disable=SC2086
compare_finished compare_easy "$work/compare_easy.json" --common $EASY_BASELINES "$work"/runs/easy_*
echo "=== done ($(( $(date +%s) - start )) s)"
pack
ls -la "$out"
