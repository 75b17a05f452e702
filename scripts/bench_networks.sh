#!/bin/bash
# Interleaved A/B of the shipped detector networks on the working tree: `doorkit bench --detector
# learned` (with a map, and with --no-map) and a cold `doorkit detect`, with
# DOORKIT_DETECTOR_NETWORK=residual and =lite0 in turn, ROUNDS times (this machine's speed drifts by
# +-20 % within minutes, so only runs taken in turn compare).
#   scripts/bench_networks.sh [ROUNDS] [N]
set -euo pipefail
rounds=${1:-3}
n=${2:-20}
here=$(cd "$(dirname "$0")/.." && pwd)
py="$here/.venv/bin/python"
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
(cd "$here" && PYTHONPATH="$here" "$py" -m pipeline.cli sim --n 1 --seed 5 --frames 3 --sensor d435i-realistic \
  --out "$scratch" >/dev/null 2>&1)
frame=$(ls "$scratch"/*.npz | head -1)
summary='import json, sys
r = json.load(sys.stdin); s = r["stages_ms"]["refined"]
print(sys.argv[1].ljust(22), " ".join("%s=%.1f" % (k, s[k]["median"]) for k in ("plane", "box", "cluster", "refine", "total")))'
for _ in $(seq "$rounds"); do
  for network in residual lite0; do
    for mode in map no-map; do
      flag=$([ "$mode" = "no-map" ] && echo "--no-map" || true)
      (cd "$here" && DOORKIT_DETECTOR_NETWORK=$network PYTHONPATH="$here" "$py" -m pipeline.cli bench --n "$n" \
        --detector learned --no-baseline $flag --json 2>/dev/null | "$py" -c "$summary" "$network $mode")
    done
    start=$(date +%s.%N)
    (cd "$here" && DOORKIT_DETECTOR_NETWORK=$network PYTHONPATH="$here" "$py" -m pipeline.cli detect "$frame" \
      --detector learned --json >/dev/null 2>&1)
    echo "$network cold detect $(echo "$(date +%s.%N) - $start" | bc) s"
  done
done
