#!/usr/bin/env bash
# `host-sim controller` in real time against an ODrive 0.6 peer the emulator did not write
# (scripts/odrive_peer.py: python-can, ODrive's own DBC from `odrive-can`, ODrive's enums from
# `odrive`) over vcan0, on scenarios/peer.toml (the paper's controller at 50 Hz on a geared arm,
# what the emulated VM holds in real time), through start-up, a drive that reports an error, a
# drive that goes silent and comes back, and the controller's stop; the peer judges every frame,
# and the judge is then shown to fail the same record with misbehaviours written into it.
#
# Inside a QEMU-booted kernel (scripts/vcan-vm.sh) when this kernel has no vcan, as the HIL
# stage. Needs target/release/host-sim. Fails loudly; never skips.
set -euo pipefail
cd "$(dirname "$0")/.."

out=out/peer
rm -rf "$out"
mkdir -p "$out"
bin=target/release/host-sim
[ -x "$bin" ] || { echo "missing $bin: cargo build --release -p host-sim" >&2; exit 1; }

inner='set -u
mkdir -p /tmp/peer
candump -L -r 268435456 vcan0 > /tmp/peer/candump.log &
dump=$!
# The peer under SCHED_FIFO below the controller (80): the drives are hardware that keeps time.
chrt -f 70 @PY@ scripts/odrive_peer.py --can vcan0 --scenario scenarios/peer.toml --out /tmp/peer/peer.json --ready /tmp/peer/ready > out/peer/peer.log 2>&1 &
peer=$!
# Python and its imports start slowly under TCG: the controller starts once the peer listens.
for _ in $(seq 600); do [ -e /tmp/peer/ready ] && break; sleep 0.1; done
[ -e /tmp/peer/ready ] || { echo "the peer did not get ready within 60 s"; kill $peer; exit 1; }
target/release/host-sim controller scenarios/peer.toml --can vcan0 --mode realtime > out/peer/controller.log 2>&1
c=$?
wait $peer
p=$?
sleep 0.3
kill $dump
cp /tmp/peer/candump.log /tmp/peer/peer.json out/peer/
echo "controller exit $c, peer exit $p"
exit $(( c | p ))'

py="$(python3 -c 'import sys; print(sys.executable)')"
python3 -c "import can, cantools, odrive_can, odrive.enums" || {
    echo "the peer needs python-can, cantools, odrive-can and odrive (the test command installs them)" >&2; exit 1; }
inner="${inner//@PY@/$py}"

run_once() {
    set +e
    bash scripts/on-vcan.sh "$out" "$inner"
    rc=$?
    set -e
}
run_once
# A period that starts more than max_lateness_us late stops the controller, as it must on an arm.
# Under TCG that is the emulated VM stalling a process (up to 100 ms has been seen), and a run
# stopped by it says nothing about the protocol the stage judges (the peer then fails it for the
# early stop): when the controller's latched fault is that, the evidence is void and the stage runs
# once more. A second stall, or any other failure, fails the stage.
if [ "$rc" -ne 0 ] && grep -q '^fault: timing violation' "$out/controller.log"; then
    echo "ODrive peer: the controller stopped on a VM stall, not on the protocol:"
    grep '^fault: \|^timing: ' "$out/controller.log" || true
    mkdir -p "$out/stalled-run"
    mv "$out"/candump.log "$out"/peer.json "$out"/peer.log "$out"/controller.log "$out/stalled-run/" 2>/dev/null || true
    echo "ODrive peer: running once more (the stalled run is kept in $out/stalled-run)"
    run_once
fi
cat "$out/peer.log"
tail -n 20 "$out/controller.log"
[ "$rc" -eq 0 ] || { echo "ODrive peer over vcan0: FAILED (exit $rc)" >&2; exit 1; }
python3 scripts/odrive_peer.py --scenario scenarios/peer.toml --check-judge "$out/peer.json" ||
    { echo "ODrive peer: the judge passed a record it must fail" >&2; exit 1; }
echo "ODrive peer over vcan0: passed"
