#!/usr/bin/env bash
# on-vcan.sh: run a shell command where vcan0 is up: on this kernel when it has (or can make)
# vcan0, else inside a QEMU-booted kernel (scripts/vcan-vm.sh) with DIR writable. Exits with the
# command's status. Shared by the HIL and ODrive-peer stages.
#
# Usage: bash scripts/on-vcan.sh DIR SCRIPT   (SCRIPT: a bash -c string)
set -u
cd "$(dirname "$0")/.."
dir=$1
script=$2
if [ ! -e /sys/class/net/vcan0 ]; then
    { modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0; } 2>/dev/null || true
fi
if [ -e /sys/class/net/vcan0 ] && grep -q 0x1 /sys/class/net/vcan0/flags 2>/dev/null; then
    echo "vcan0 is up on this kernel: running natively"
    bash -c "$script"
else
    echo "no vcan0 on this kernel: running inside a QEMU-booted kernel"
    bash scripts/vcan-vm.sh --memory 2G --rwdir "$dir" -- bash -c "$script"
fi
