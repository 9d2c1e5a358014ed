#!/usr/bin/env bash
# Runs every check of the project, in named stages; the README's test command and what CI runs.
# Installs what it needs first. Any stage that fails stops the run with a non-zero exit code.
set -euo pipefail
cd "$(dirname "$0")/.."

# Each stage's wall time is printed when the next begins, and the whole run's at the end.
START=$(date +%s)
STAGE_AT=$START
stage() {
    local now
    now=$(date +%s)
    [ -n "${STAGE:-}" ] && printf '(stage took %d s)\n' $((now - STAGE_AT))
    STAGE=$1
    STAGE_AT=$now
    printf '\n=== %s\n' "$1"
}
THUMB=thumbv7em-none-eabihf

stage "toolchain (rust-toolchain.toml: 1.95.0 + $THUMB, clippy, rustfmt)"
rustup toolchain install
rustup target list --installed | grep -qx "$THUMB" || { echo "target $THUMB missing after install" >&2; exit 1; }

stage "host CPU (.cargo/config.toml builds for x86-64-v3: AVX2, FMA, BMI2)"
# Without them every host binary dies with SIGILL; say so here, once, instead.
# (RUSTFLAGS, when set, replaces those flags: then the CPU is the caller's choice.)
if [ -z "${RUSTFLAGS:-}" ]; then
    for f in avx2 fma bmi2; do
        grep -qw "$f" /proc/cpuinfo || { echo "this CPU lacks $f: run with RUSTFLAGS=\"-C target-cpu=x86-64\"" >&2; exit 1; }
    done
    echo "avx2 fma bmi2: present"
else
    echo "RUSTFLAGS set ($RUSTFLAGS): the build's CPU flags are the caller's"
fi

stage "Debian tools (rt-tests for the jitter yardstick; the vcan VM provisions its own)"
if ! command -v cyclictest >/dev/null; then
    apt-get update -q
    apt-get install -y -q --no-install-recommends rt-tests
fi
command -v cyclictest

stage "python tools (cantools: DBC checks; odrive-can, odrive: ODrive's own DBC and enums; mcap: MCAP read-back; websockets: live-view client)"
python3 -c "import cantools" 2>/dev/null || pip install --quiet "cantools==45.1.0"
python3 -c "import mcap, zstandard" 2>/dev/null || pip install --quiet "mcap==1.6.0" "zstandard==0.26.0"
python3 -c "import websockets" 2>/dev/null || pip install --quiet "websockets==15.0.1"
python3 -c "import odrive_can" 2>/dev/null || pip install --quiet "odrive-can==2.1.0"
# python-can (a dependency of odrive-can): the ODrive peer's bus.
python3 -c "import can" 2>/dev/null || pip install --quiet "python-can==4.6.1"
# ODrive's own package for its enums only (its USB and asyncio dependencies are not needed).
python3 -c "import importlib.util as u; assert u.find_spec('odrive')" 2>/dev/null || pip install --quiet --no-deps "odrive==0.6.11.post1"
python3 -c "import cantools; print('cantools', cantools.__version__)"

stage "fmt"
cargo fmt --all -- --check

stage "clippy (host, all targets; MCU build of the no_std crates)"
cargo clippy --all-targets -- -D warnings
cargo clippy --release --target "$THUMB" -p seam -p scalar -p ctrl -p manipulator -p canproto -p cycle -p drive-emu -p closed-loop -p mcu -p firmware -- -D warnings
cargo clippy --release --target "$THUMB" -p firmware --no-default-features --features stm32f405 -- -D warnings

stage "doc: cargo doc --workspace --no-deps with warnings as errors (the firmware documents on the host)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps

stage "test (host: unit, property, closed-loop scenario and CLI tests)"
cargo test

stage "DBC: the codec against crates/canproto/odrive-cansimple-0.6.dbc through cantools"
cargo test -p canproto --test dbc -- --ignored

stage "DBC: the project's DBC against ODrive's own (firmware 0.6.10, from the odrive-can package), message by message and signal by signal"
python3 scripts/dbc_compare.py crates/canproto/odrive-cansimple-0.6.dbc

stage "thumb: the no_std crates built for thumbv7em-none-eabihf (the firmware stages link them with no allocator)"
cargo check-thumb

stage "firmware: the closed loop on a Cortex-M4F under QEMU mps2-an386 (scripts/fw-qemu.sh), built from scenarios/paper.toml"
bash scripts/fw-qemu.sh

stage "firmware: supervision under QEMU with injected faults (scripts/fw-faults.sh): overrun, hung interrupt and the watchdog, panic, bus-offs, a dead bus"
bash scripts/fw-faults.sh

stage "firmware: built from a second scenario file (other gains, bounds, reference, node ids, faults) and run under QEMU"
bash scripts/fw-qemu.sh scenarios/variant.toml

stage "firmware: an invalid scenario file fails the firmware build, naming the file and the field"
mkdir -p out/fw
sed 's/^k4 = 2.0/k4 = 0.5/' scenarios/paper.toml > out/fw/invalid.toml
if FIRMWARE_SCENARIO=out/fw/invalid.toml cargo fw > out/fw/invalid.log 2>&1; then
    echo "the firmware built from an invalid scenario" >&2
    exit 1
fi
grep -F "out/fw/invalid.toml: controller.joint[1].k4 = 0.5 must be > 0.5" out/fw/invalid.log

stage "firmware: the STM32F405 board build (bxCAN1 1 Mbit/s, TIM2 1 kHz, RTT): builds, no allocator, fits"
cargo fw-stm32
elf=target/thumbv7em-none-eabihf/firmware/firmware
if nm "$elf" | grep -Ei '__rust_(alloc|dealloc|realloc)|__rdl_alloc|__rg_alloc'; then
    echo "allocation symbols found in the STM32F405 build" >&2
    exit 1
fi
# (Not `tee /dev/stderr`: reopening stderr truncates a log file it is redirected to.)
size "$elf"
size "$elf" | awk 'NR == 2 {
    flash = $1 + $2; ram = $2 + $3
    printf "STM32F405 build: flash %d B, static RAM %d B (the stack comes on top; measured under QEMU)\n", flash, ram
    if (flash > 131072 || ram > 65536) { print "over the 128 KiB / 64 KiB budget"; exit 1 }
}'

stage "main job: cargo run --release -p host-sim -- run --out out/paper"
rm -rf out/paper
cargo run --release -p host-sim -- run --out out/paper
python3 - <<'PY'
import json, os
s = json.load(open("out/paper/summary.json"))
bad = [j["joint"] for j in s["joints"] if not j["inside_bounds"]]
assert not bad, f"joints {bad} left their bounds"
for f in ["trace.csv", "fig3_tracking.png", "fig4_error.png", "fig5_torque.png", "fig6_h_hat.png", "fig7_lambda_hat.png", "fig8_isolation.png"]:
    assert os.path.getsize(os.path.join("out/paper", f)) > 0, f
print(f"paper scenario: both joints inside their bounds at every step; {s['sim_s'] / s['wall_s']:.0f} simulated s per wall s")
PY

stage "odrive-setup: the odrivetool commands for both scenarios, run against a recording stand-in with the odrive package's enums, checked against the scenario files"
for sc in scenarios/paper.toml scenarios/variant.toml; do
    target/release/host-sim odrive-setup "$sc" --torque-constant-nm-a 4 --brake-gpio 3 | python3 scripts/odrive_setup_check.py "$sc"
done

stage "MCAP: the paper run streamed to trace.mcap (zstd chunks), read back with the Python mcap reader against trace.csv and the bus"
rm -rf out/paper-mcap
target/release/host-sim run --mcap --no-plots --out out/paper-mcap
python3 - <<'PY'
import csv, json
from mcap.reader import make_reader
rows = list(csv.reader(open("out/paper-mcap/trace.csv")))
names, rows = rows[0], rows[1:]
trace, can, last = [], {"cmd": {}, "from_drive": 0, "to_drive": 0}, 0
with open("out/paper-mcap/trace.mcap", "rb") as f:
    reader = make_reader(f)
    for schema, channel, msg in reader.iter_messages():
        assert msg.log_time >= last, "log times go back"
        last = msg.log_time
        m = json.loads(msg.data)
        if channel.topic == "/trace":
            trace.append(m)
        else:
            assert channel.topic == "/can", channel.topic
            can["cmd"][m["cmd"]] = can["cmd"].get(m["cmd"], 0) + 1
            can["from_drive" if m["from_drive"] else "to_drive"] += 1
            assert m["id"] == m["node"] << 5 | m["cmd"] and m["dlc"] == len(m["data"])
assert len(trace) == len(rows) == 20000, (len(trace), len(rows))
for k in range(0, len(rows), 997):
    for n, v in zip(names, rows[k]):
        got = trace[k][n]
        assert (got is None and v == "nan") or float(v) == got, (k, n, v, got)
# Every period the cycle sends Set_Input_Torque (0x0E) to the 4 drives; the drives send heartbeats
# (0x01) every 100 ms and encoder reports (0x09).
assert can["cmd"].get(0x0E, 0) >= 4 * 20000, can
assert can["cmd"].get(0x01, 0) >= 4 * 200 and can["cmd"].get(0x09, 0) >= 2 * 20000, can
print(f"trace.mcap: {len(trace)} trace rows equal to trace.csv, {sum(can['cmd'].values())} CAN frames "
      f"({can['to_drive']} to the drives, {can['from_drive']} from them)")
PY

stage "campaign: scenarios/campaign-stuck.toml (216 cases in parallel, expected verdicts asserted), and the same in two shards merged back, which must give the same results"
rm -rf out/campaign out/campaign-1 out/campaign-2 out/campaign-merged
target/release/host-sim campaign scenarios/campaign-stuck.toml --out out/campaign
target/release/host-sim campaign scenarios/campaign-stuck.toml --shard 1/2 --no-plots --out out/campaign-1
target/release/host-sim campaign scenarios/campaign-stuck.toml --shard 2/2 --no-plots --out out/campaign-2
target/release/host-sim campaign merge --out out/campaign-merged out/campaign-1 out/campaign-2
cmp out/campaign/results.csv out/campaign-merged/results.csv
test -s out/campaign/heatmap_joint1.png && test -s out/campaign/heatmap_joint2.png

stage "soak: 8 simulated hours of scenarios/soak.toml (real drives' sensing, re-allocating) with the 256-node network and with 2 % frame loss and delays; 10 minutes with the 6561-node network and of the noiseless paper scenario (all four 8-hour runs: scripts/soak.sh)"
# Each run exits 1 unless both errors stay inside at every period, lambda_hat in its set, the
# drives clamped in < 0.1 % and the command's sign flips over 5 Nm in < 0.5 % of periods, and
# no drive is flagged without a fault scheduled on it. Two at a time, one per core.
# `job NAME CMD...` starts CMD in the background, output to out/NAME.log; `jobs_done` waits for
# every job started, shows their logs, and fails naming each one that failed.
JOBS=()
job() {
    local name=$1
    shift
    "$@" --out "out/$name" > "out/$name.log" 2>&1 &
    JOBS+=("$name:$!")
}
jobs_done() {
    local failed=() j
    for j in "${JOBS[@]}"; do
        wait "${j#*:}" || failed+=("${j%%:*}")
        cat "out/${j%%:*}.log"
    done
    JOBS=()
    [ "${#failed[@]}" -eq 0 ] || { echo "failed: ${failed[*]}" >&2; exit 1; }
}
mkdir -p out
job soak-256 target/release/host-sim soak scenarios/soak.toml --window-s 600
job soak-lossy target/release/host-sim soak scenarios/soak-lossy.toml --window-s 600
jobs_done
job soak-6561 target/release/host-sim soak scenarios/soak.toml --duration-s 600 --grid-levels=-1,0,1
job soak-paper target/release/host-sim soak --duration-s 600
jobs_done

stage "jitter: the real control cycle at 1 kHz against cyclictest, 20 interleaved one-second slices each, decided on the median slice"
target/release/host-sim jitter --seconds 20 --check

stage "HIL: host-sim drives + host-sim controller as two processes over vcan0 (QEMU-booted kernel)"
bash scripts/hil-vcan.sh

stage "ODrive peer: host-sim controller in real time at 50 Hz over vcan0 against scripts/odrive_peer.py (python-can, ODrive's DBC and enums; start-up, a reported error, a silent drive back, the stop)"
bash scripts/peer-vcan.sh

stage "benchmarks compile and run once (criterion --test; the paired benchmark one round)"
cargo bench -p host-sim --bench step -- --test
cargo bench -p host-sim --bench paired -- --test

stage "fuzzing: the codec, the cycle, the scenario parser and the controller, 45 s each from fuzz/corpus (scripts/fuzz.sh; nightly and cargo-fuzz installed if missing)"
FUZZ_SECONDS=45 bash scripts/fuzz.sh

echo
printf '(stage took %d s)\n' $(( $(date +%s) - STAGE_AT ))
echo "all stages passed in $(( $(date +%s) - START )) s"
