#!/usr/bin/env bash
# vcan-vm.sh: run a command inside a QEMU-booted Linux kernel that has a
# virtual CAN interface `vcan0` up.
#
# Why: the host kernel of our dev/CI machines has no CAN support at all
# (no AF_CAN, no vcan, and modules cannot be loaded), so SocketCAN tests run
# in a throwaway VM booted with virtme-ng (vng). The VM sees the host's root
# filesystem (read-only), so binaries built on the host run in it as they are.
#
# Usage:
#   bash scripts/vcan-vm.sh [--rwdir DIR]... [--timeout SECS] [--memory SIZE] -- COMMAND [ARG]...
#
#   COMMAND [ARG]... is run as an argument vector (like `env` or `timeout`),
#   as root, in the caller's working directory, with modules vcan and can-raw
#   loaded and vcan0 up. For shell syntax pass e.g. `bash -c '...'`.
#   COMMAND gets no stdin (/dev/null); its stdout/stderr are the script's.
#
#   --rwdir DIR    make DIR (host path, created if missing) writable inside the
#                  VM, with writes visible on the host. May be repeated. The
#                  repo's out/ is always writable. Everything else is
#                  read-only or a throwaway overlay (e.g. /tmp, /var): files
#                  written there are LOST when the VM exits.
#   --timeout SECS limit for the whole VM run (boot + COMMAND + shutdown);
#                  default 600, or $VCAN_VM_TIMEOUT.
#   --memory SIZE  guest memory (default 1G, or $VCAN_VM_MEMORY).
#
#   $VCAN_VM_KERNEL=/boot/vmlinuz-VER forces a kernel (it must have vcan.ko).
#
# Exit status: COMMAND's exit status. Otherwise 124 if the VM run timed out,
# 125 if provisioning, booting or the vcan0 setup failed (with a message on
# stderr saying which).
#
# Provisioning (idempotent, needs root and the Debian/PyPI registries only if
# something is missing): Debian qemu-system-x86, linux-image-amd64, can-utils,
# busybox-static, iproute2, kmod; virtme-ng from PyPI. apt is dry-run first
# and any removal it wants is refused, except two known ones: the image's
# backported qemu-utils (Breaks Debian 12's qemu-system 7.2; it is replaced
# by Debian 12's qemu-utils) and plain busybox (replaced by busybox-static).
#
# Timing inside the VM is emulated (TCG, no KVM) and meaningless: do not
# assert on latency/jitter measured in it.
set -euo pipefail

readonly VNG_VERSION="1.42"
readonly DEBS=(qemu-system-x86 linux-image-amd64 can-utils busybox-static iproute2 kmod)

log() { echo "vcan-vm: $*" >&2; }
die() {
  echo "vcan-vm: ERROR: $*" >&2
  exit 125
}

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
timeout_s="${VCAN_VM_TIMEOUT:-600}"
memory="${VCAN_VM_MEMORY:-1G}"
rwdirs=("$repo/out")

while [[ $# -gt 0 ]]; do
  case "$1" in
    --rwdir) [[ $# -ge 2 ]] || die "--rwdir needs a directory"; rwdirs+=("$2"); shift 2 ;;
    --rwdir=*) rwdirs+=("${1#--rwdir=}"); shift ;;
    --timeout) [[ $# -ge 2 ]] || die "--timeout needs seconds"; timeout_s="$2"; shift 2 ;;
    --timeout=*) timeout_s="${1#--timeout=}"; shift ;;
    --memory) [[ $# -ge 2 ]] || die "--memory needs a size"; memory="$2"; shift 2 ;;
    --memory=*) memory="${1#--memory=}"; shift ;;
    --) shift; break ;;
    -h | --help) sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) die "unknown option '$1' (usage: $0 [--rwdir DIR]... [--timeout SECS] [--memory SIZE] -- COMMAND...)" ;;
  esac
done
[[ $# -gt 0 ]] || die "no COMMAND given (usage: $0 [--rwdir DIR]... -- COMMAND...)"
[[ "$timeout_s" =~ ^[0-9]+$ && "$timeout_s" -gt 0 ]] || die "--timeout must be a positive integer, got '$timeout_s'"

# ---------------------------------------------------------------- provisioning

deb_installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q 'install ok installed'; }

missing=()
for p in "${DEBS[@]}"; do deb_installed "$p" || missing+=("$p"); done
apt_install() {
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "$@" >>"$apt_log" 2>&1
}
if [[ ${#missing[@]} -gt 0 ]]; then
  [[ "$(id -u)" -eq 0 ]] || die "missing Debian packages (${missing[*]}) and not root to install them"
  apt_log=/tmp/vcan-vm-apt.log
  : >"$apt_log"
  log "installing Debian packages: ${missing[*]} (log: $apt_log)"
  apt-get update -q >>"$apt_log" 2>&1 || { tail -n 20 "$apt_log" >&2; die "apt-get update failed"; }
  # Dry run first: apt may want to remove installed packages to make room.
  # Known and accepted: the machine image ships a backported qemu-utils
  # (qemu-img 10.x) that Breaks Debian 12's qemu-system 7.2, and initramfs
  # pulls plain busybox, which busybox-static replaces (same /bin/busybox).
  # Anything else is refused rather than silently wrecking the machine.
  sim="$(DEBIAN_FRONTEND=noninteractive apt-get -s install -y --no-install-recommends "${missing[@]}" 2>>"$apt_log")" ||
    { tail -n 20 "$apt_log" >&2; die "apt-get cannot resolve: ${missing[*]}"; }
  mapfile -t removals < <(awk '/^Remv /{print $2}' <<<"$sim")
  restore_qemu_utils=0
  for r in "${removals[@]}"; do
    case "$r" in
      qemu-utils) restore_qemu_utils=1; log "warning: apt replaces the image's qemu-utils (qemu-img) with Debian 12's, to fit qemu-system-x86" ;;
      busybox) log "note: busybox is replaced by busybox-static (vng needs a static one)" ;;
      *) die "installing ${missing[*]} would remove '$r' (all removals: ${removals[*]}); refusing. Install by hand if that is OK." ;;
    esac
  done
  # Recommends (qemu GUI, OVMF, firmware, apparmor...) are not needed by vng
  # and would double the download.
  apt_install "${missing[@]}" || { tail -n 20 "$apt_log" >&2; die "apt-get could not install: ${missing[*]}"; }
  if [[ $restore_qemu_utils -eq 1 ]] && ! deb_installed qemu-utils; then
    # Keep qemu-img/qemu-nbd on the machine, in the version that fits.
    apt_install qemu-utils || log "warning: could not reinstall qemu-utils (qemu-img is now missing)"
  fi
fi
for p in "${DEBS[@]}"; do deb_installed "$p" || die "Debian package $p is still not installed (see /tmp/vcan-vm-apt.log)"; done
for c in qemu-system-x86_64 candump cansend ip modprobe timeout; do
  command -v "$c" >/dev/null || die "'$c' not found on PATH even though its package is installed"
done

# pip may put vng in a scripts dir that is not on PATH (e.g. pyenv without
# shims, or ~/.local/bin), so look there as well.
find_vng() {
  command -v vng 2>/dev/null && return 0
  local d
  for d in "$(python3 -c 'import sysconfig; print(sysconfig.get_path("scripts"))' 2>/dev/null)" \
    "$(python3 -c 'import site; print(site.getuserbase())' 2>/dev/null)/bin"; do
    [[ -n "$d" && -x "$d/vng" ]] && { echo "$d/vng"; return 0; }
  done
  return 1
}
if ! vng="$(find_vng)"; then
  command -v python3 >/dev/null || die "python3 not found; it is needed to install virtme-ng"
  log "installing virtme-ng==$VNG_VERSION from PyPI (log: /tmp/vcan-vm-pip.log)"
  if ! python3 -m pip install -q "virtme-ng==$VNG_VERSION" >/tmp/vcan-vm-pip.log 2>&1; then
    # Debian's own python refuses system-wide pip installs (PEP 668).
    if grep -q externally-managed /tmp/vcan-vm-pip.log &&
      python3 -m pip install -q --break-system-packages "virtme-ng==$VNG_VERSION" >>/tmp/vcan-vm-pip.log 2>&1; then
      :
    else
      tail -n 20 /tmp/vcan-vm-pip.log >&2
      die "pip could not install virtme-ng==$VNG_VERSION"
    fi
  fi
  hash -r
  vng="$(find_vng)" || die "virtme-ng installed but no 'vng' executable found"
fi

# Newest kernel in /boot whose modules include vcan (the host's running
# kernel is typically not in /boot at all, and has no CAN anyway).
pick_kernel() {
  local k ver
  local -a kernels=(/boot/vmlinuz-*)
  [[ -e "${kernels[0]}" ]] || return 1
  for k in $(printf '%s\n' "${kernels[@]}" | sort -rV); do
    ver="${k#/boot/vmlinuz-}"
    if compgen -G "/lib/modules/$ver/kernel/drivers/net/can/vcan.ko*" >/dev/null &&
      compgen -G "/lib/modules/$ver/kernel/net/can/can-raw.ko*" >/dev/null; then
      echo "$k"
      return 0
    fi
  done
  return 1
}
if [[ -n "${VCAN_VM_KERNEL:-}" ]]; then
  kernel="$VCAN_VM_KERNEL"
  [[ -r "$kernel" ]] || die "VCAN_VM_KERNEL=$kernel is not a readable file"
else
  kernel="$(pick_kernel)" || die "no /boot/vmlinuz-* with vcan.ko and can-raw.ko under /lib/modules/<ver>/ (is linux-image-amd64 installed?)"
fi

# -------------------------------------------------------------------- the run

# Per-run state dir, shared read-write with the guest: the guest script writes
# markers and COMMAND's exit code here, so the host never has to trust vng's
# own exit status to know whether COMMAND ran and how it ended.
state="$(mktemp -d /tmp/vcan-vm.XXXXXX)"
trap 'rm -rf "$state"' EXIT

vng_rw=(--rwdir "$state")
seen=" "
for d in "${rwdirs[@]}"; do
  mkdir -p "$d" || die "cannot create --rwdir $d"
  d="$(cd "$d" && pwd -P)"
  # vng treats '=' as guestpath=hostpath and qemu's -fsdev splits on ','.
  [[ "$d" != *[=,]* ]] || die "--rwdir path may not contain '=' or ',': $d"
  [[ "$seen" == *" $d "* ]] && continue
  seen+="$d "
  vng_rw+=(--rwdir "$d")
done

cwd="$(pwd -P)"
{
  echo '#!/bin/bash'
  echo "state=$(printf '%q' "$state")"
  echo "cd $(printf '%q' "$cwd") || { echo 'vcan-vm(guest): cannot cd to working dir' >&2; exit 1; }"
  cat <<'EOF'
# Loud on failure: a test that silently ran without vcan0 would prove nothing.
if ! { modprobe vcan && modprobe can-raw && ip link add dev vcan0 type vcan && ip link set up vcan0; } >"$state/setup.log" 2>&1; then
  echo "vcan-vm(guest): setting up vcan0 failed:" >&2
  cat "$state/setup.log" >&2
  : >"$state/setup-failed"
  exit 1
fi
: >"$state/started"
EOF
  printf '%q ' "$@"
  cat <<'EOF'
</dev/null
rc=$?
echo "$rc" >"$state/rc"
exit "$rc"
EOF
} >"$state/guest.sh"

log "booting $kernel in QEMU (TCG, $memory, timeout ${timeout_s}s)"
start=$SECONDS
# vng makes qemu write the guest's stdout/stderr by opening /proc/self/fd/1
# and /proc/self/fd/2 as files, i.e. with O_TRUNC and offset 0: if our stdout
# or stderr is a regular file (a CI log, `> log 2>&1`), everything written to
# it before would be wiped and later writes would overwrite each other. So
# qemu only ever gets pipes, and cat copies them to our real stdout/stderr.
mkfifo "$state/stderr.fifo"
cat <"$state/stderr.fifo" >&2 &
errcat=$!
set +e
# timeout (without --foreground) signals its whole process group on expiry,
# which takes qemu down with vng; -k escalates to SIGKILL if TERM is ignored.
# --disable-kvm: KVM hangs on these machines; TCG works.
# --force-9p: virtiofsd is not available; 9p shares the host root.
timeout -k 15 "$timeout_s" "$vng" --disable-kvm --force-9p --run "$kernel" --memory "$memory" \
  "${vng_rw[@]}" --cwd "$cwd" --exec "bash $state/guest.sh" </dev/null 2>"$state/stderr.fifo" | cat
vng_rc=${PIPESTATUS[0]}
wait "$errcat"
set -e
elapsed=$((SECONDS - start))

if [[ -f "$state/rc" ]]; then
  rc="$(<"$state/rc")"
  [[ "$rc" =~ ^[0-9]+$ ]] || die "guest wrote a malformed exit code '$rc'"
  if [[ $vng_rc -eq 124 ]]; then
    log "warning: COMMAND finished (exit $rc) but the VM did not shut down before the ${timeout_s}s timeout"
  fi
  log "COMMAND exited $rc (VM run ${elapsed}s wall)"
  exit "$rc"
fi
if [[ $vng_rc -eq 124 || $vng_rc -eq 137 ]]; then
  echo "vcan-vm: ERROR: TIMEOUT: VM run exceeded ${timeout_s}s and was killed; COMMAND did not finish" >&2
  exit 124
fi
[[ -f "$state/setup-failed" ]] && die "vcan0 could not be set up inside the VM (see messages above)"
[[ -f "$state/started" ]] && die "COMMAND started but no exit code was recorded (guest crashed? vng exit $vng_rc)"
die "the VM did not boot or did not run the guest script (vng exit $vng_rc after ${elapsed}s; see its messages above)"
