#!/usr/bin/env bash
# The Debian packages the firmware needs: build it for the Nano (arduino-mk, arduino-core-avr,
# gcc-avr, avr-libc), flash it (avrdude), and test it on this machine (a C compiler for the host
# build of the core, simavr and libsimavr-dev for firmware in the loop).
# Installs what is missing when run as root; otherwise prints the one command to run and fails.
set -euo pipefail
PACKAGES=(gcc make gcc-avr binutils-avr avr-libc arduino-core-avr arduino-mk avrdude simavr
          libsimavr-dev)
missing=()
for pkg in "${PACKAGES[@]}"; do
    status=$(dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null || true)
    [[ "$status" == 'install ok installed' ]] || missing+=("$pkg")
done
[[ ${#missing[@]} -eq 0 ]] && exit 0
cmd="apt-get install -y --no-install-recommends ${missing[*]}"
if [[ $(id -u) -ne 0 ]]; then
    echo "firmware: missing Debian packages; run: sudo apt-get update && sudo $cmd" >&2
    exit 1
fi
echo "firmware: installing ${missing[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -q >/dev/null
$cmd >/dev/null
