#!/usr/bin/env bash
# Runs benchmark suites on the GPU machine of the device tool and packs every suite's JSON + log
# into $OUT/bench.tar.gz (re-packed after each suite, so a cut-off call still returns what ran).
# Usage, from the project root on that machine:
#   bash experiments/device/benchmarks.sh render:150 env:120     # suite[:timeout seconds], in order
#   PRETRAIN_RUN=420 bash experiments/device/benchmarks.sh pretrain:150   # then the 819k-frame run
#   REF_TAR=ref.tar bash experiments/device/benchmarks.sh mapping:200   # each suite also from
#     the tree in ref.tar (git archive <previous commit> -o ref.tar), first: the same-call reference
# Wheels for what the GPU image lacks come from .whl/ (bash ../shared/tools/device-wheels.sh tqdm imageio).
set -uo pipefail
out=${OUT:-bench_out}
work=/tmp/bench
# Only the small result files travel back (setup.sh's pack; checkpoints stay on the machine).
pack_name=bench pack_files=(-name '*.json' -o -name '*.jsonl' -o -name '*.log' -o -name '*.txt' -o -name '*.png'
                            -o -name '*.md' -o -name '*.py')
source experiments/device/setup.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$work/gpu.txt" || true
# bench SUITE SECONDS NAME WHAT: one suite from the current directory's tree into $work/NAME.{json,log}.
bench() {
  echo "=== suite $1, $4 (timeout $2s) ===" | tee "$work/$3.log"
  local start; start=$(date +%s)
  timeout "$2" python3 experiments/benchmark.py --suite="$1" --json="$work/$3.json" ${BENCH_ARGS:-} 2>&1 \
    | grep -v -e 'Failed to import' | tee -a "$work/$3.log"
  echo "=== suite $1, $4: rc ${PIPESTATUS[0]}, $(( $(date +%s) - start ))s ===" | tee -a "$work/$3.log"
  pack
}
if [ -n "${REF_TAR:-}" ]; then
  mkdir -p /tmp/ref_tree && tar -xf "$REF_TAR" -C /tmp/ref_tree || exit 1
fi
for item in "$@"; do
  s=${item%%:*}; t=${item#*:}; [ "$t" = "$item" ] && t=600
  if [ -n "${REF_TAR:-}" ]; then
    (cd /tmp/ref_tree && PYTHONPATH=/tmp/site:/tmp/ref_tree bench "$s" "$t" "ref_$s" "reference tree $REF_TAR")
  fi
  bench "$s" "$t" "$s" "this tree"
done
if [ -n "${PRETRAIN_RUN:-}" ]; then
  echo "=== pretraining run, paper preset (timeout ${PRETRAIN_RUN}s) ==="
  timeout "$PRETRAIN_RUN" python3 experiments/pretrain_ecl.py --workdir="$work/ecl_paper" --preset=paper \
    ${PRETRAIN_ARGS:-} 2>&1 | grep -v -e 'Failed to import' | tee "$work/pretrain_run.log"
  echo "=== pretraining run: rc ${PIPESTATUS[0]} ===" | tee -a "$work/pretrain_run.log"
  pack
fi
ls -la "$out"
