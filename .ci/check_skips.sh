#!/usr/bin/env bash
# Compare the node ids pytest skipped (one a line, written by tests/conftest.py to $1) with the reasoned
# list in .ci/expected_skips.txt; exit 1 with both differences listed when they differ.
set -euo pipefail
cd "$(dirname "$0")/.."
skipped_file="$1"
expected=$(grep -v '^[[:space:]]*\(#\|$\)' .ci/expected_skips.txt | sed 's/[[:space:]]*#.*$//' | sort -u)
if grep -v '^[[:space:]]*\(#\|$\)' .ci/expected_skips.txt | grep -qv '#'; then
  echo "check_skips: every line of .ci/expected_skips.txt needs its reason after '#'" >&2
  exit 1
fi
actual=$(sort -u "$skipped_file")
unexpected=$(comm -13 <(printf '%s\n' "$expected") <(printf '%s\n' "$actual") | sed '/^$/d')
missing=$(comm -23 <(printf '%s\n' "$expected") <(printf '%s\n' "$actual") | sed '/^$/d')
if [[ -n "$unexpected" || -n "$missing" ]]; then
  [[ -n "$unexpected" ]] && printf 'skipped, but not on .ci/expected_skips.txt (fix the cause, or list it with a reason):\n%s\n' "$unexpected" >&2
  [[ -n "$missing" ]] && printf 'on .ci/expected_skips.txt, but not skipped (take it off the list):\n%s\n' "$missing" >&2
  exit 1
fi
echo "check_skips: the $(printf '%s\n' "$actual" | sed '/^$/d' | wc -l) skipped tests are the expected ones"
