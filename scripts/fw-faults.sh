#!/usr/bin/env bash
# The firmware's supervision on the target CPU: the paper scenario's firmware under QEMU
# mps2-an386, with faults injected from the semihosting command line (firmware/src/board/qemu.rs,
# `Inject`), each run checked for what the firmware must do:
#   overrun@5000:2050     one control interrupt runs 2.05 ms long: the next period is reported
#                         1.2 ms late (not modulo a period: 0.2 ms, under the 0.5 ms limit) and the
#                         cycle stops with the timing fault; every drive stopped
#   hang@5000             the control interrupt never returns: the watchdog's NMI stops every
#                         drive ~10 ms later, its reset follows, and the boot after it keeps the
#                         drives stopped (UnexpectedReset) instead of starting again
#   panic@5000            a panic with the control state borrowed: the panic stop still reaches
#                         every drive
#   busoff@5000:3         one 3 ms bus-off: counted, recovered, the run goes on inside its bounds
#   busoff@5000:2x3/200   three bus-offs within a second: the cycle stops (CanBusOff) and the
#                         Estop repeats reach every drive once the bus is back
#   busoff@0:60000        a dead bus from power-on: start-up ends in its timeout naming every
#                         node, never a hang
# Usage: bash scripts/fw-faults.sh (builds the firmware from scenarios/paper.toml if needed).
# Installs qemu-system-arm if missing. Fails loudly; never skips.
set -euo pipefail
cd "$(dirname "$0")/.."
export FIRMWARE_SCENARIO=scenarios/paper.toml
if ! command -v qemu-system-arm >/dev/null; then
    apt-get update -q
    apt-get install -y -q --no-install-recommends qemu-system-arm
fi
cargo fw
elf=target/thumbv7em-none-eabihf/firmware/firmware
out=out/fw/faults
rm -rf "$out"
mkdir -p "$out"

run() { # run NAME [INJECT]
    local args="enable=on,target=native"
    [ -n "${2:-}" ] && args="$args,arg=firmware,arg=inject=$2"
    set +e
    timeout 300 qemu-system-arm -cpu cortex-m4 -machine mps2-an386 -nographic -monitor none -serial none \
        -semihosting-config "$args" -icount shift=3 -kernel "$elf" > "$out/$1.log" 2>&1
    echo $? > "$out/$1.rc"
    set -e
    echo "$1 (${2:-no fault}): exit $(cat "$out/$1.rc")"
}

run nominal
run overrun overrun@5000:2050
run hang hang@5000
run panic panic@5000
run busoff busoff@5000:3
run flapping busoff@5000:2x3/200
run deadbus busoff@0:60000
run badarg busoff@5000

OUT=$out python3 - <<'PY'
import os, re
out = os.environ["OUT"]
def load(name):
    return open(f"{out}/{name}.log").read(), int(open(f"{out}/{name}.rc").read())
def field(log, key):
    m = re.search(rf"\b{key}=(\S+)", log)
    assert m, f"no {key}= in the log"
    return m.group(1)
def check(cond, what):
    assert cond, what
    print("  ok:", what)

nominal, rc = load("nominal")
check(rc == 0 and field(nominal, "inside") == "true", "nominal run inside its bounds, exit 0")
m_nom = [float(field(nominal, f"min_margin{i}")) for i in (1, 2)]

log, rc = load("overrun")
late = int(re.search(r"^fault=timing violation: period started (\d+) us late", log, re.M).group(1))
check(rc != 0 and late >= 1000, f"overrun: reported {late} us late (a period or more), exit {rc}")
check(late - 1000 < 500, f"overrun: read modulo a period it would be {late - 1000} us, under the 500 us limit: silent before")
check(field(log, "overruns") == "1" and field(log, "missed_periods") == "1", "overrun: one overrun, one period missed")
check(field(log, "drives_stopped") == "4/4", "overrun: every drive stopped")

log, rc = load("hang")
m = re.search(r"^watchdog t=(\S+): .* drives_stopped=(\S+);", log, re.M)
check(m is not None, "hang: the watchdog's NMI ran")
t = float(m.group(1))
check(5.005 <= t <= 5.015, f"hang: the watchdog fired at {t:.4f} s, {1000 * (t - 4.999):.1f} ms after the last feed")
check(m.group(2) == "4/4", "hang: the NMI stopped every drive")
boot2 = log[m.end():]
check("reset cause: independent watchdog" in boot2, "hang: the machine was reset and the boot saw the watchdog")
check(field(boot2, "reset_cause") == "independent" and field(boot2, "stop_frames") == "8", "hang: the boot after it sent zero torque and Estop to the 4 drives")
check(re.search(r"^fault=restarted after a reset", boot2, re.M) and "control starts" not in boot2 and rc != 0, "hang: control did not start again")

log, rc = load("panic")
m = re.search(r"^panic stop t=(\S+): .* drives_stopped=(\S+)$", log, re.M)
check("panic: injected in period 5000" in log and m and m.group(2) == "4/4" and rc != 0, "panic: the panic stop reached every drive with the state borrowed")

log, rc = load("busoff")
check(rc == 0 and field(log, "inside") == "true" and field(log, "fault") == "none", "one 3 ms bus-off: the run goes on inside its bounds, exit 0")
check(field(log, "bus_off_events") == "1" and field(log, "bus_off_recoveries") == "1" and field(log, "longest_bus_off_us") == "3000", "one 3 ms bus-off: counted and recovered")
m_bo = [float(field(log, f"min_margin{i}")) for i in (1, 2)]
check(all(abs(a - b) / b < 0.02 for a, b in zip(m_bo, m_nom)), f"one bus-off: margins {m_bo} within 2 % of the nominal {m_nom}")

log, rc = load("flapping")
check(rc != 0 and re.search(r"^fault=CAN bus-off too often \(3 since start\)", log, re.M), "three bus-offs in a second stop the cycle")
check(field(log, "drives_stopped") == "4/4", "flapping: the Estop repeats reached every drive once the bus was back")

log, rc = load("deadbus")
check(rc != 0 and re.search(r"^fault=drive nodes .* not ready at start-up", log, re.M), "a dead bus from power-on: start-up times out naming the drives")

log, rc = load("badarg")
check(rc != 0 and "error: bad inject= argument" in log, "a malformed inject= argument is refused")
print("firmware supervision under QEMU: passed")
PY
