#!/usr/bin/env bash
# Every benchmark of `deltasort bench` in one go, within 5 minutes, one JSON each.
#
#   pip install -e ".[gpu]"          # the CUDA build of jaxlib (CPU-only hosts: plain install)
#   scripts/gpu_bench.sh [OUT_DIR]   # default bench_results/
#
# Writes OUT_DIR/<name>.json for every benchmark (docs/formats.md#bench-json; each
# names its "platform" and device), OUT_DIR/devices.txt (what JAX and nvidia-smi see),
# OUT_DIR/<name>.log (stderr) and OUT_DIR/summary.txt: beats per second beside the
# targets of issue 14 on one H100-class GPU (greedy >= 1e7 beats/s; GA >= 1,000 beats
# planned per second at population 100 x 300 generations). A benchmark that fails or
# runs out of its time share is reported as such; the others still run.
#
# Batch sizes: the command's GPU defaults fill one GPU (see `deltasort bench --help`);
# override with GREEDY_BATCH, POLICY_BATCH, CONTINUOUS_BATCH, GA_BATCH. A dry run on a
# CPU: GREEDY_BATCH=4096 POLICY_BATCH=4096 CONTINUOUS_BATCH=256 GA_BATCH=8 scripts/gpu_bench.sh
# TOTAL_S (default 290) bounds the whole script.
set -u -o pipefail

OUT=${1:-bench_results}
TOTAL_S=${TOTAL_S:-290}
read -r -a DELTASORT <<< "${DELTASORT:-deltasort}"  # e.g. DELTASORT="python -m deltasort_jax"
GREEDY_BATCH=${GREEDY_BATCH:-262144}
POLICY_BATCH=${POLICY_BATCH:-262144}
CONTINUOUS_BATCH=${CONTINUOUS_BATCH:-65536}
GA_BATCH=${GA_BATCH:-16384}
mkdir -p "$OUT"
start=$(date +%s)

{
  date -u +"%Y-%m-%dT%H:%M:%SZ"
  python -c "import jax; print('jax', jax.__version__, jax.default_backend(), jax.devices())" 2>&1
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null || echo "nvidia-smi: none"
} > "$OUT/devices.txt"
cat "$OUT/devices.txt"

# name, share of the remaining time (percent), then the bench options
run() {
  local name=$1 share=$2
  shift 2
  local left=$(( TOTAL_S - ($(date +%s) - start) ))
  local limit=$(( left * share / 100 ))
  if (( limit < 10 )); then
    echo "$name: skipped (no time left)" | tee -a "$OUT/status.txt"
    return
  fi
  local t0=$(date +%s)
  if timeout --signal=INT --kill-after=10 "$limit" "${DELTASORT[@]}" bench "$@" --json \
      > "$OUT/$name.json.tmp" 2> "$OUT/$name.log"; then
    mv "$OUT/$name.json.tmp" "$OUT/$name.json"
    echo "$name: ok in $(( $(date +%s) - t0 )) s" | tee -a "$OUT/status.txt"
  else
    local rc=$?
    rm -f "$OUT/$name.json.tmp"
    echo "$name: FAILED (exit $rc after $(( $(date +%s) - t0 )) s, limit $limit s; see $OUT/$name.log)" \
      | tee -a "$OUT/status.txt"
  fi
}

: > "$OUT/status.txt"
# the shares split what is left at each start: about 40 s each for the policies, the
# rest (about 2 min) for the GA at the paper's sizes
run greedy            15 --policy greedy    --batch "$GREEDY_BATCH"
run greedy_nc         17 --policy greedy_nc --batch "$POLICY_BATCH"
run fs                20 --policy fs        --batch "$POLICY_BATCH"
run greedy_continuous 25 --policy greedy    --batch "$CONTINUOUS_BATCH" --mode continuous --beats 50
run ga                97 --policy ga        --batch "$GA_BATCH" --pop-size 100 --generations 300 --numpy-beats 1

python - "$OUT" <<'EOF' | tee "$OUT/summary.txt"
import json, sys
from pathlib import Path

out = Path(sys.argv[1])
targets = {"greedy": 1e7, "ga": 1e3}
for name in ("greedy", "greedy_nc", "fs", "greedy_continuous", "ga"):
    path = out / f"{name}.json"
    if not path.exists():
        print(f"{name:18s} no result (see {name}.log)")
        continue
    d = json.loads(path.read_text())
    rate = d.get("beats_per_s") or d.get("runs_per_s")
    where = f"{d.get('platform', '?')} x{d.get('devices', '?')} {d.get('device_kind', '')}".strip()
    line = f"{name:18s} {rate:14.4g} /s  batch {d.get('batch')}  on {where}"
    if name in targets:
        line += f"  (target {targets[name]:.0e}: {'met' if rate and rate >= targets[name] else 'NOT met'})"
    print(line)
EOF
echo "total $(( $(date +%s) - start )) s; JSONs in $OUT/"
