#!/usr/bin/env bash
# Where the control cycle's instructions go on the target CPU: builds the firmware from a
# scenario cut to SECONDS of virtual time (default 0.5), runs it under QEMU mps2-an386 with
# -icount shift=3 and a log of every translated block and every block executed
# (-d in_asm,exec,nochain), and counts each instruction executed inside the measured window
# (between the two SysTick reads of ClosedLoop::step that bracket frames in, the controller
# step and frames out: the window fw-qemu.sh's cycle_instructions measure). The counts are
# mapped to source functions with llvm-symbolizer (innermost inlined function) and printed per
# period on average, the largest first, and then the same for the run's worst period alone (the
# one fw-qemu.sh's `max` reports: which work coincided there). A diagnostic, not a check: the
# log, about 1.4 GB per second of virtual time, is streamed through a pipe, never stored.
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
mkfifo "$work/q.log"
timeout 1800 qemu-system-arm -cpu cortex-m4 -machine mps2-an386 -nographic -monitor none -serial none \
    -semihosting-config enable=on,target=native -icount shift=3 -kernel "$work/fw.elf" \
    -d in_asm,exec,nochain -D "$work/q.log" > "$work/out.txt" 2>&1 &
qemu=$!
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
# Per translated block (by its first pc): its pcs, and whether it holds either read. Executions
# are counted per block, in the whole run and in the current period; the worst period is kept.
blocks, info = {}, {}
total_runs, window, on, periods = collections.Counter(), collections.Counter(), False, 0
# Who calls the out-of-line helpers (memcpy, memset): the block executed before each entry.
helpers = {}
for line in dis:
    m = re.match(r"^([0-9a-f]+) <(__aeabi_mem\w+)>:$", line)
    if m:
        helpers[int(m.group(1), 16)] = m.group(2)
callers, prev = collections.Counter(), None
window_n, worst_n, worst, worst_at = 0, -1, None, None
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
                info[first] = (len(pcs), any(start <= p <= start + 10 for p in pcs),
                               any(stop <= p <= stop + 10 for p in pcs))
            inb = False
        if line.startswith(b"Trace"):
            i = line.index(b"[")
            b = int(line[i + 10:i + 18], 16)
            n, has_start, has_stop = info.get(b, (0, False, False))
            if on:
                window[b] += 1
                window_n += n
                if b in helpers and prev is not None:
                    callers[(helpers[b], blocks[prev][-1])] += 1
            prev = b
            if has_start:
                on, periods = True, periods + 1
                window, window_n = collections.Counter(), 0
            if has_stop and on:
                on = False
                total_runs.update(window)
                if window_n > worst_n:
                    worst_n, worst, worst_at = window_n, window, periods
def symbolized(runs):
    """Instructions executed per pc in `runs` (block executions), each pc with its symbolizer
    answer (function and location lines, innermost first)."""
    counts = collections.Counter()
    for b, k in runs.items():
        for p in blocks[b]:
            counts[p] += k
    pcs = sorted(counts)
    out = subprocess.run(["llvm-symbolizer", f"--obj={work}/fw.elf", "--inlining", "--demangle"],
                         input="\n".join(hex(p) for p in pcs) + "\n", capture_output=True, text=True).stdout
    return counts, zip(pcs, out.strip("\n").split("\n\n"))
def by_function(runs, with_caller=False):
    counts, answers = symbolized(runs)
    by = collections.Counter()
    for p, s in answers:
        frames = s.split("\n")
        name = re.sub(r"::h[0-9a-f]{16}$", "", frames[0])[-100:]
        if with_caller and len(frames) >= 4:
            # Where the innermost function was inlined: the caller's source line.
            caller = re.sub(r"::h[0-9a-f]{16}$", "", frames[2])[-50:]
            name = f"{name[-50:]}  <- {caller} {frames[3].split('/')[-1]}"
        by[name] += counts[p]
    return by, sum(counts.values())
by, total = by_function(total_runs)
print(f"{periods} periods measured, {total / max(periods, 1):.0f} instructions per period in the window; by innermost function:")
for name, n in by.most_common(40):
    print(f"{n / max(periods, 1):8.1f}  {name}")
if callers:
    sites = sorted(callers)
    out = subprocess.run(["llvm-symbolizer", f"--obj={work}/fw.elf", "--inlining", "--demangle"],
                         input="\n".join(hex(p) for _, p in sites) + "\n", capture_output=True, text=True).stdout
    print("calls of the memory helpers per period, by call site (innermost function, then its caller):")
    rows = []
    for (h, p), s in zip(sites, out.strip("\n").split("\n\n")):
        frames = s.split("\n")
        where = " <- ".join(re.sub(r"::h[0-9a-f]{16}$", "", frames[k])[-70:] + " " + frames[k + 1].split("/")[-1]
                            for k in range(0, min(len(frames), 4), 2))
        rows.append((callers[(h, p)] / max(periods, 1), h, where))
    for n, h, where in sorted(rows, reverse=True)[:15]:
        print(f"{n:8.2f}  {h}  {where}")
if worst is not None:
    by, total = by_function(worst)
    print(f"the worst period, the {worst_at}th measured: {total} instructions (counted from the trace; the window's "
          "SysTick reads make fw-qemu.sh's figure a few instructions different); by innermost function:")
    for name, n in by.most_common(40):
        print(f"{n:8d}  {name}")
    by, _ = by_function(worst, with_caller=True)
    print("the same by innermost function and the line it was inlined at:")
    for name, n in by.most_common(60):
        print(f"{n:8d}  {name}")
    # PROFILE_FILE=name.rs: the worst period's instructions by the line of that file they come
    # from (directly or through what was inlined there).
    target = os.environ.get("PROFILE_FILE")
    if target:
        counts, answers = symbolized(worst)
        lines = collections.Counter()
        for p, s in answers:
            locs = [l.split("/")[-1] for l in s.split("\n")[1::2]]
            hit = next((l for l in locs if l.startswith(target + ":")), None)
            if hit:
                lines[hit.rsplit(":", 1)[0]] += counts[p]
        print(f"the worst period by line of {target}: {sum(lines.values())} instructions")
        for l, n in sorted(lines.items(), key=lambda x: int(x[0].split(":")[1])):
            print(f"{n:8d}  {l}")
PY
wait "$qemu"
grep -E "^result|^cycle_instructions" "$work/out.txt"
