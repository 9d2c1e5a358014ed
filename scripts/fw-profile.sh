#!/usr/bin/env bash
# Where the control cycle's instructions go on the target CPU: builds the firmware from a
# scenario cut to SECONDS of virtual time (default 0.5), runs it under QEMU mps2-an386 with
# -icount shift=3 and a log of every translated block and every block executed
# (-d in_asm,exec,nochain), and counts each instruction executed inside the measured window
# (between the two SysTick reads of ClosedLoop::step that bracket frames in, the controller
# step and frames out: the window fw-qemu.sh's cycle_instructions measure). The counts are
# mapped to source functions with llvm-symbolizer (innermost inlined function) and printed per
# period, the largest first. A diagnostic, not a check: the log is about 1.4 GB per second of
# virtual time, written under a temporary folder and removed.
# Usage: bash scripts/fw-profile.sh [SCENARIO.toml] [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
scenario=${1:-scenarios/paper.toml}
seconds=${2:-0.5}
for t in qemu-system-arm llvm-objdump llvm-symbolizer; do
    command -v "$t" >/dev/null || { echo "fw-profile: $t is needed (apt-get install qemu-system-arm llvm)" >&2; exit 1; }
done
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
sed "s/^duration_s = .*/duration_s = $seconds/" "$scenario" > "$work/scenario.toml"
FIRMWARE_SCENARIO="$work/scenario.toml" cargo fw
cp target/thumbv7em-none-eabihf/firmware/firmware "$work/fw.elf"
llvm-objdump -d --no-show-raw-insn "$work/fw.elf" > "$work/fw.dis"
timeout 900 qemu-system-arm -cpu cortex-m4 -machine mps2-an386 -nographic -monitor none -serial none \
    -semihosting-config enable=on,target=native -icount shift=3 -kernel "$work/fw.elf" \
    -d in_asm,exec,nochain -D "$work/q.log" > "$work/out.txt" 2>&1
grep -E "^result|^cycle_instructions" "$work/out.txt"
WORK=$work python3 - <<'PY'
import collections, os, re, subprocess
work = os.environ["WORK"]
# The window: the two reads of SysTick's current value (0xE000E018: movw #57368, movt #57344)
# in ClosedLoop::step, the first starting the measurement and the second ending it.
dis = open(f"{work}/fw.dis").read().split("\n")
fn, reads = None, []
for line in dis:
    m = re.match(r"^([0-9a-f]+) <(.*)>:$", line)
    # Mapping symbols ($t, $d) mark code and data inside a function, not a new one.
    if m and not m.group(2).startswith("$"):
        fn = m.group(2)
        continue
    if fn and "ClosedLoop" in fn and "4step" in fn and re.search(r"movw\s+\w+, #57368$", line):
        reads.append(int(line.split(":")[0], 16))
assert len(reads) == 2, f"expected the two SysTick reads in ClosedLoop::step, found {len(reads)}: {reads}"
start, stop = reads
blocks, counts, on = {}, collections.Counter(), False
periods = 0
with open(f"{work}/q.log", "rb") as f:
    first, pcs, inb = None, [], False
    for line in f:
        if line.startswith(b"IN: "):
            inb, first, pcs = True, None, []
            continue
        if inb and line.startswith(b"0x"):
            pc = int(line[2:10], 16)
            first = pc if first is None else first
            pcs.append(pc)
            continue
        if inb:
            if first is not None:
                blocks[first] = pcs
            inb = False
        if line.startswith(b"Trace"):
            i = line.index(b"[")
            pcs_ = blocks.get(int(line[i + 10:i + 18], 16), [])
            if on:
                for p in pcs_:
                    counts[p] += 1
            if any(start <= p <= start + 10 for p in pcs_):
                on, periods = True, periods + 1
            if any(stop <= p <= stop + 10 for p in pcs_):
                on = False
pcs = sorted(counts)
out = subprocess.run(["llvm-symbolizer", f"--obj={work}/fw.elf", "--inlining", "--demangle"],
                     input="\n".join(hex(p) for p in pcs) + "\n", capture_output=True, text=True).stdout
by = collections.Counter()
for p, b in zip(pcs, out.strip("\n").split("\n\n")):
    name = b.split("\n")[0]
    name = re.sub(r"::h[0-9a-f]{16}$", "", name)
    by[name[-100:]] += counts[p]
total = sum(counts.values())
print(f"{periods} periods measured, {total / max(periods, 1):.0f} instructions per period in the window; by innermost function:")
for name, n in by.most_common(40):
    print(f"{n / max(periods, 1):8.1f}  {name}")
PY
