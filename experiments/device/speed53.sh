#!/usr/bin/env bash
# Mapping and planning speed (issue 53) on the GPU machine, one device call per PARTS (default:
# agent_easy agent_hard actions, about 7.5 minutes on an H100, at most 520 s of its steps' limits;
# PARTS=maps at most 8 minutes, its three steps' limits):
#   0. maps: experiments/benchmark.py --suite=mapping at RES, BATCH: env alone, env + maps with M2D's
#      channels stored as words (MapConfig.packed_window, the default) and M2D alone, then the same
#      with the byte layout (variant bytes: packed_window=False, the reference) and packed again
#      (A-B-A in one process), then --suite=agent's FBE with packed maps against the byte layout
#      (variant bytes: map.packed_window=False) in the same process, and compare_actions.py on the 500
#      easy val episodes: FBE on words against FBE on bytes, step for step;
#   1. agent_easy: experiments/benchmark.py --suite=agent at RES=128x128, BATCH=1024 on easy houses, in
#      one process: the env alone, env + both maps (words), FBE with today's planner on the maps it reads
#      (M2D and labels), and the variants cloud (the same FBE on the full wrapper, M3D sampled and fused
#      every step, as every FBE row before it), reference (the first planner: checks every 16 sweeps, no
#      compact solves, every solve swept whole) and bytes (today's FBE on M2D's byte layout, and the
#      env + maps with it);
#   2. actions: experiments/analysis/compare_actions.py on the 500 easy val episodes
#      (docs/results/baselines/val_episodes.npz, its fingerprint renewed by regenerate_episodes.py
#      when only that changed) at RES, batches of 500, noisy segmenter: today's FBE against the
#      reference planner, the episodes and steps whose actions differ, SR/SPL of each;
#   3. profile: experiments/benchmarks/profile_mapping.py (PROFILE_PROGRAMS, default env, mapped, map2d,
#      fbe), the per-part shares and the bytes each part writes (not in the default PARTS);
#   4. agent_hard: step 1 on HARD_SCENES=10 hard houses (48 m maps; a hard house takes seconds to
#      generate on the host).
# Every step's JSON and log land in $OUT/speed53.tar.gz (re-packed after each step); the table goes
# to stdout and $OUT/speed53.md.
# Usage, from the project root on that machine:  bash experiments/device/speed53.sh
#   PARTS=maps bash experiments/device/speed53.sh          # the M2D storage rows alone
# Toy size on a CPU (a few minutes):
#   JAX_PLATFORMS=cpu NO_WHEELS=1 RES=16x16 BATCH=2 STEPS=2 SCENES=1 EPISODES=2 EVAL_BATCH=2 MAX_STEPS=8 \
#     OUT=/tmp/speed53 bash experiments/device/speed53.sh
#   JAX_PLATFORMS=cpu NO_WHEELS=1 RES=16x16 BATCH=2 STEPS=2 SCENES=1 MAP_SCENES=1 EPISODES=2 EVAL_BATCH=2 \
#     MAX_STEPS=8 PARTS=maps OUT=/tmp/speed53 bash experiments/device/speed53.sh
set -uo pipefail
out=${OUT:-speed53_out}
work=/tmp/speed53
pack_name=speed53 pack_files=(-name '*.json' -o -name '*.log' -o -name '*.md')  # pack and step: setup.sh
source experiments/device/setup.sh
PY=${PY:-python3}
RES=${RES:-128x128}
BATCH=${BATCH:-1024}
STEPS=${STEPS:-16}
SCENES=${SCENES:-25}
REFERENCE="reference:plan_check_every=16,compact_planning=False,replan_every=1,reuse_unchanged_plan=False,crop_planning=False"
CLOUD="cloud:wrapper.cloud=True"
export PARTS=${PARTS:-agent_easy agent_hard actions}
agent_suite() {  # NAME TIMEOUT PRESET SCENES [--agent-variant=... first]
  local name=$1 limit=$2 preset=$3 scenes=$4; shift 4
  step "$name" "$limit" $PY experiments/benchmark.py --suite=agent --agent-res="$RES" --agent-batches="$BATCH" \
    --agent-steps="$STEPS" --agent-scenes="$scenes" --agent-preset="$preset" "$@" --agent-variant="$REFERENCE" \
    --agent-variant=bytes:map.packed_window=False --json="$work/$name.json"
}
has() { [[ " $PARTS " == *" $1 "* ]]; }
episodes=$work/val_episodes.npz
val_episodes() {  # the 500 easy val episodes, their fingerprint renewed (once per call)
  [ -n "${episodes_ready:-}" ] && return
  episodes_ready=1
  cp docs/results/baselines/val_episodes.npz "$episodes"
  $PY experiments/analysis/regenerate_episodes.py --file="$episodes" --split=val --seed=0 --min-start-distance=1.0 \
    2>&1 | grep -v -e 'Failed to import' -e 'scene/s]' | tee "$work/episodes.log"
}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader > "$work/gpu.log" 2>&1 || true
if has maps; then
  step maps "${MAPS_TIMEOUT:-170}" $PY experiments/benchmark.py --suite=mapping --map-res="$RES" --map-batches="$BATCH" \
    --map-steps="$STEPS" --map-scenes="${MAP_SCENES:-5}" --no-knn --map-variant=bytes:packed_window=False \
    --map-variant=packed:packed_window=True --json="$work/maps.json"
  step maps_agent "${MAPS_AGENT_TIMEOUT:-150}" $PY experiments/benchmark.py --suite=agent --agent-res="$RES" \
    --agent-batches="$BATCH" --agent-steps="$STEPS" --agent-scenes="$SCENES" \
    --agent-variant=bytes:map.packed_window=False --json="$work/maps_agent.json"
  val_episodes
  step maps_actions "${MAPS_ACTIONS_TIMEOUT:-150}" $PY experiments/analysis/compare_actions.py --agent=fbe \
    --segmenter=noisy --episodes="${EPISODES:-500}" --episode-file="$episodes" \
    --res="$RES" --batch="${EVAL_BATCH:-500}" ${MAX_STEPS:+--max-steps=$MAX_STEPS} --variant=bytes:map.packed_window=False \
    --variant=words --out="$work/maps_actions"
fi
has agent_easy && agent_suite agent_easy "${EASY_TIMEOUT:-200}" easy "$SCENES" --agent-variant="$CLOUD"
has agent_hard && agent_suite agent_hard "${HARD_TIMEOUT:-220}" hard "${HARD_SCENES:-10}" --agent-variant="$CLOUD"
if has actions; then
val_episodes
step actions "${ACTIONS_TIMEOUT:-120}" $PY experiments/analysis/compare_actions.py --agent=fbe --segmenter=noisy \
  --episodes="${EPISODES:-500}" --episode-file="$episodes" --res="$RES" --batch="${EVAL_BATCH:-500}" \
  ${MAX_STEPS:+--max-steps=$MAX_STEPS} --variant="$REFERENCE" --variant=today --out="$work/actions"
fi
has profile && step profile "${PROFILE_TIMEOUT:-150}" $PY experiments/benchmarks/profile_mapping.py --batch="$BATCH" --res="$RES" \
  --steps="${PROFILE_STEPS:-8}" --scenes="${PROFILE_SCENES:-5}" --programs="${PROFILE_PROGRAMS:-env,mapped,map2d,fbe}" \
  --top=12 --out="$work/hlo"
$PY - "$work" <<'EOF' | tee "$work/speed53.md"
import json, os, sys
work = sys.argv[1]
parts = os.environ["PARTS"].split()
path = os.path.join(work, "maps.json")
if "maps" in parts and os.path.exists(path):
    print("| M2D storage | env + maps steps/s (mapping adds) | M2D alone updates/s |\n|---|---|---|")
    for r in json.load(open(path))["rows"]:
        print(f"| env alone, {r['batch']}, {r['res']} | {r['env_steps_per_s']:,.0f} | |")
        print(f"| words (packed_window, default) | {r['mapped_steps_per_s']:,.0f} ({100 * r['overhead']:.0f}%) | "
              f"{r['map2d_per_s']:,.0f} |")
        for name in ("bytes", "packed"):
            if f"variant_{name}_mapped_steps_per_s" in r:
                print(f"| {name} (variant) | {r[f'variant_{name}_mapped_steps_per_s']:,.0f} "
                      f"({100 * r[f'variant_{name}_overhead']:.0f}%) | {r[f'variant_{name}_map2d_per_s']:,.0f} |")
path = os.path.join(work, "maps_agent.json")
if "maps" in parts and os.path.exists(path):
    for r in json.load(open(path))["rows"]:
        print(f"\nFBE, {r['batch']}, {r['res']}: words {r['agent_steps_per_s']:,.0f} steps/s, bytes "
              f"{r.get('variant_bytes_steps_per_s', float('nan')):,.0f}; env + maps {r['env_mapping_steps_per_s']:,.0f}, "
              f"env alone {r['env_steps_per_s']:,.0f}\n")
if "agent_easy" in parts or "agent_hard" in parts:
    print("| houses | batch, res | env alone | env + maps, words (mapping adds) | env + maps, bytes | FBE today "
          "| FBE with M3D kept | FBE reference | FBE today on bytes | one full solve |")
    print("|---|---|---|---|---|---|---|---|---|---|")
for name in ("agent_easy", "agent_hard"):
    path = os.path.join(work, f"{name}.json")
    if name not in parts:
        continue
    if not os.path.exists(path):
        print(f"| {name[6:]} | not measured (see {name}.log) ||||||||")
        continue
    for r in json.load(open(path))["rows"]:
        v = lambda k: f"{r[k]:,.0f}" if k in r else "-"
        ratio = lambda k: f" ({r['agent_steps_per_s'] / r[k]:.2f}x)" if k in r else ""
        print(f"| {r.get('preset', name[6:])} ({r.get('map_size', '?')} cells) | {r['batch']}, {r['res']} | {v('env_steps_per_s')} | "
              f"{v('env_mapping_steps_per_s')} ({100 * r['mapping_overhead']:.0f}%) | {v('variant_bytes_env_mapping_steps_per_s')} | "
              f"{v('agent_steps_per_s')} | {v('variant_cloud_steps_per_s')}{ratio('variant_cloud_steps_per_s')} | "
              f"{v('variant_reference_steps_per_s')}{ratio('variant_reference_steps_per_s')} | "
              f"{v('variant_bytes_steps_per_s')} | {r['geodesic_ms_per_batch_call']:.1f} ms |")
if "agent_easy" in parts or "agent_hard" in parts:
    print("\n(x: FBE today's steps/s over the variant's, same run)")
for part in ("maps", "actions"):
    path = os.path.join(work, "maps_actions" if part == "maps" else "actions", "compare.json")
    if part not in parts or not os.path.exists(path):
        continue
    print("\nActions against the reference (500 easy val episodes unless told):")
    for pair, res in json.load(open(path))["report"].items():
        print(f"- {pair}: {res['same']} of {res['episodes']} episodes the same step for step, "
              f"{res['steps_differing']} of {res['steps_compared']} steps differ")
EOF
has actions && grep -h -e '^reference (' -e '^today (' "$work/actions.log" 2>/dev/null
has maps && grep -h -e '^bytes (' -e '^words (' "$work/maps_actions.log" 2>/dev/null
has profile && grep -h -A12 -e '^# .* by part' "$work/profile.log" 2>/dev/null | grep '^#'
pack
ls -la "$out"
