#!/usr/bin/env bash
# Install the Debian packages doorkit needs, only those missing. Usage: system_deps.sh runtime|test
set -euo pipefail
runtime=(libusb-1.0-0 libgomp1)
test=(chromium postgresql)
want=("${runtime[@]}")
[ "${1:-runtime}" = test ] && want=("${test[@]}")
missing=()
for pkg in "${want[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
# PostgreSQL may come from the machine image instead of Debian's package: initdb on PATH is enough.
if [[ " ${missing[*]-} " == *" postgresql "* ]] && command -v initdb >/dev/null && command -v pg_ctl >/dev/null; then
  missing=("${missing[@]/postgresql}")
fi
missing=($(printf '%s\n' "${missing[@]-}" | grep -v '^$' || true))
[ ${#missing[@]} -eq 0 ] && exit 0
echo "installing system packages: ${missing[*]}"
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
