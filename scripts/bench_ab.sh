#!/bin/bash
# Interleaved speed comparison: `doorkit bench --detector learned` on an older revision and on the
# working tree, in turn, ROUNDS times (this machine's speed drifts by +-20 % within minutes, so only
# runs taken in turn compare). The older revision is checked out in a temporary git worktree and
# runs on this tree's .venv.
#   scripts/bench_ab.sh cf3d46c 5
set -euo pipefail
base=${1:?usage: scripts/bench_ab.sh REV [ROUNDS]}
rounds=${2:-5}
here=$(cd "$(dirname "$0")/.." && pwd)
py="$here/.venv/bin/python"
tree=$(mktemp -d)
trap 'git -C "$here" worktree remove --force "$tree" >/dev/null 2>&1 || true' EXIT
git -C "$here" worktree add -f --detach "$tree" "$base" -q
summary='import json, sys
r = json.load(sys.stdin); s = r["stages_ms"]["refined"]
print(sys.argv[1].ljust(10), " ".join("%s=%.1f" % (k, s[k]["median"]) for k in ("plane", "box", "cluster", "refine", "total")))'
for _ in $(seq "$rounds"); do
  for t in "$tree" "$here"; do
    label=$([ "$t" = "$here" ] && echo "now" || echo "$base")
    (cd "$t" && PYTHONPATH="$t" "$py" -m pipeline.cli bench --n 20 --detector learned --json 2>/dev/null | "$py" -c "$summary" "$label")
  done
done
