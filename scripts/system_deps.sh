#!/usr/bin/env bash
# Install the Debian packages doorkit needs, only those missing. Usage: system_deps.sh runtime|test|docker
set -euo pipefail
runtime=(libusb-1.0-0 libgomp1 libgl1 libegl1 libopengl0 libegl-mesa0 libgl1-mesa-dri)
test=(chromium postgresql)
# make docker-test: the container engine, its OCI runtime, the base-image builder, a compose-file checker.
docker=(podman runc debootstrap docker-compose curl)
case "${1:-runtime}" in
  runtime) want=("${runtime[@]}") ;;
  test) want=("${test[@]}") ;;
  docker) want=("${docker[@]}") ;;
  *) echo "system_deps.sh: unknown set '$1' (runtime, test or docker)" >&2; exit 2 ;;
esac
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
