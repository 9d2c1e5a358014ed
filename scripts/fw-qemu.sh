#!/usr/bin/env bash
# The firmware on the target CPU: builds it for thumbv7em-none-eabihf from a scenario file
# (default scenarios/paper.toml; the build script writes the firmware's configuration from it),
# checks that no allocation symbol is linked and that flash and RAM fit the budget, runs the
# scenario on QEMU mps2-an386 (Cortex-M4 with FPU; the emulated drives and arm run on the same
# chip, in f32) with -icount for deterministic instruction counts, and compares it with the
# host's f32 run of the same file.
# Usage: bash scripts/fw-qemu.sh [SCENARIO.toml]
# Installs qemu-system-arm if missing. Fails loudly; never skips.
set -euo pipefail
cd "$(dirname "$0")/.."
scenario=${1:-scenarios/paper.toml}
[ -f "$scenario" ] || { echo "no scenario file $scenario" >&2; exit 1; }
export FIRMWARE_SCENARIO=$scenario

if ! command -v qemu-system-arm >/dev/null; then
    apt-get update -q
    apt-get install -y -q --no-install-recommends qemu-system-arm
fi
out=out/fw/$(basename "$scenario" .toml)
rm -rf "$out"
mkdir -p "$out"
elf=target/thumbv7em-none-eabihf/firmware/firmware

cargo fw
if nm "$elf" | grep -Ei '__rust_(alloc|dealloc|realloc)|__rdl_alloc|__rg_alloc'; then
    echo "allocation symbols found in $elf" >&2
    exit 1
fi
size "$elf" | tee "$out/size.txt"

start=$(date +%s)
set +e
timeout 600 qemu-system-arm -cpu cortex-m4 -machine mps2-an386 -nographic -monitor none -serial none \
    -semihosting-config enable=on,target=native -icount shift=3 -kernel "$elf" > "$out/qemu.log" 2>&1
rc=$?
set -e
echo "QEMU run: $(( $(date +%s) - start )) s wall, exit $rc"
grep -vE '^sample' "$out/qemu.log"
[ "$rc" -eq 0 ] || { echo "firmware run failed (exit $rc)" >&2; exit 1; }

cargo build --release -p host-sim
target/release/host-sim run "$scenario" --precision f32 --no-plots --out "$out/host" > /dev/null

OUT=$out python3 - <<'PY'
import csv, json, os, re
out = os.environ["OUT"]
log = open(f"{out}/qemu.log").read()
steps = json.load(open(f"{out}/host/summary.json"))["steps"]
res = dict(re.findall(r"(\w+)=(\S+)", re.search(r"^result .*$", log, re.M).group(0)))
assert res["inside"] == "true" and int(res["periods"]) == steps, (res, steps)
instr = dict(re.findall(r"(p50|p99|max)<?=(\d+)", re.search(r"^cycle_instructions .*$", log, re.M).group(0)))
stack = int(re.search(r"stack_used_bytes=(\d+)", log).group(1))
text, data, bss = map(int, open(f"{out}/size.txt").read().split("\n")[1].split()[:3])
flash, ram = text + data, data + bss + stack
print(f"flash {flash} B (text {text} + data {data}), RAM {ram} B (data {data} + bss {bss} + stack {stack})")
assert flash <= 128 * 1024, f"flash {flash} B exceeds 128 KiB"
assert ram <= 64 * 1024, f"RAM {ram} B exceeds 64 KiB"

# Agreement with the host's f32 run of the same scenario. The controllers are the same f32
# code; the difference is the plant, f32 on the chip and f64 on the host. The same bound as the
# host's f32-against-f64 test: 1e-5 rad in e (1/8000 of the settled bound), 1e-3 relative in
# lambda_hat. (Measured: 1.2e-6 rad and 3e-6.)
host = {}
with open(f"{out}/host/trace.csv") as f:
    for row in csv.DictReader(f):
        host[round(float(row["t_s"]), 3)] = row
worst_e, worst_l, n = 0.0, 0.0, 0
for m in re.finditer(r"^sample t=(\S+) e1=(\S+) e2=(\S+) lambda1=(\S+) lambda2=(\S+)", log, re.M):
    t = round(float(m.group(1)), 3)
    h = host[t]
    for i in range(2):
        worst_e = max(worst_e, abs(float(m.group(2 + i)) - float(h[f"e{i+1}_rad"])))
        if t > 0:
            lh = float(h[f"lambda_hat{i+1}"])
            worst_l = max(worst_l, abs(float(m.group(4 + i)) - lh) / lh)
    n += 1
assert n == steps // 1000, f"{n} samples for {steps} periods"
assert worst_e < 1e-5, f"firmware and host differ by {worst_e} rad in e"
assert worst_l < 1e-3, f"firmware and host differ by {worst_l} in lambda_hat"
print(f"firmware vs host f32 run: max |de| {worst_e:.2e} rad, max relative d lambda_hat {worst_l:.2e} over {n} samples")
print(f"control cycle on the target: p50 <= {instr['p50']}, p99 <= {instr['p99']}, max {instr['max']} instructions "
      f"over {res['periods']} periods (budget 10,000)")
# The budget that leaves room for a 10 kHz loop on a 168 MHz chip, on the worst cycle of the
# run (the start-up transition, which also formats a log line), not a percentile.
assert int(instr["max"]) <= 10000, f"worst control cycle {instr['max']} instructions exceeds the 10,000 budget"
PY
echo "firmware under QEMU ($scenario): passed"
