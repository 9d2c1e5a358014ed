#!/usr/bin/env bash
# Hardware-in-the-loop style test over a real SocketCAN interface: `host-sim drives` (emulated
# ODrives and arm) and `host-sim controller` (the control cycle) as two processes over vcan0 on
# the paper's scenario (drive 2 of each joint silently stuck from 5 s to 10 s), in lockstep,
# with the traffic captured by `candump -L`. Then, on the host: both errors inside their bounds at
# every period, the stuck drives' frames in the capture (still CLOSED_LOOP, no error, commanded
# every period), and every captured frame decoded by cantools with the project's DBC.
#
# The kernel here has no CAN, so the two processes run inside a QEMU-booted kernel
# (scripts/vcan-vm.sh); where vcan0 already exists and is up, they run natively.
# Needs target/release/host-sim (built by scripts/test-all.sh). Fails loudly; never skips.
set -euo pipefail
cd "$(dirname "$0")/.."

out=out/hil
rm -rf "$out"
mkdir -p "$out"
bin=target/release/host-sim
[ -x "$bin" ] || { echo "missing $bin: cargo build --release -p host-sim" >&2; exit 1; }

inner='set -u
# The capture goes to RAM inside the VM first: writing it through 9p as it comes is too slow and
# the socket buffer would overflow (candump drops frames silently).
mkdir -p /tmp/hil
ip link set lo up
candump -L -r 268435456 vcan0 > /tmp/hil/candump.log &
dump=$!
# Both live views, each watched by a Foxglove WebSocket client (scripts/foxglove_probe.py, on the
# `websockets` package) that records what arrives for the checks below; each run waits for its
# subscriber.
@PY@ scripts/foxglove_probe.py ws://127.0.0.1:8765 /tmp/hil/live-controller.json > out/hil/probe-controller.log 2>&1 &
pc=$!
@PY@ scripts/foxglove_probe.py ws://127.0.0.1:8766 /tmp/hil/live-drives.json > out/hil/probe-drives.log 2>&1 &
pd=$!
target/release/host-sim controller --can vcan0 --mode lockstep --foxglove 127.0.0.1:8765 --foxglove-wait-s 60 > out/hil/controller.log 2>&1 &
ctl=$!
sleep 0.5
target/release/host-sim drives --can vcan0 --mode lockstep --out out/hil --no-plots --foxglove 127.0.0.1:8766 --foxglove-wait-s 60 > out/hil/drives.log 2>&1
d=$?
wait $ctl
c=$?
wait $pc
p1=$?
wait $pd
p2=$?
sleep 0.5
kill $dump
cp /tmp/hil/candump.log /tmp/hil/live-controller.json /tmp/hil/live-drives.json out/hil/
echo "drives exit $d, controller exit $c, probes exit $p1 $p2"
# The stop on a signal: a second lockstep run, the controller sent SIGTERM after 3 s; it must
# send zero torque and Estop to every drive, see them on the bus, and exit 130.
candump -L -r 268435456 vcan0 > /tmp/hil/sigterm.log &
dump=$!
# This run also serves both live views with no client: they must not hold the run up.
target/release/host-sim controller --can vcan0 --mode lockstep --foxglove 0.0.0.0:0 --foxglove-wait-s 0 > out/hil/sigterm-controller.log 2>&1 &
ctl=$!
sleep 0.5
target/release/host-sim drives --can vcan0 --mode lockstep --out /tmp/hil/sigterm-drives --no-plots --foxglove 0.0.0.0:0 --foxglove-wait-s 0 > /dev/null 2>&1 &
drv=$!
sleep 3
kill -TERM $ctl
wait $ctl
echo $? > out/hil/sigterm-exit
kill $drv 2>/dev/null
wait $drv 2>/dev/null
sleep 0.5
kill $dump
cp /tmp/hil/sigterm.log out/hil/sigterm.log
echo "controller exit on SIGTERM: $(cat out/hil/sigterm-exit)"
exit $(( d | c | p1 | p2 ))'

# The probes need the host's Python (where the test command installed `websockets`): inside the
# VM the PATH may find another one.
py="$(python3 -c 'import sys; print(sys.executable)')"
python3 -c "import websockets" || { echo "the live-view probes need websockets (pip install websockets==15.0.1)" >&2; exit 1; }
inner="${inner//@PY@/$py}"

start=$(date +%s)
# Where this kernel can make vcan0 itself, no VM is needed (scripts/on-vcan.sh).
bash scripts/on-vcan.sh "$out" "$inner"
echo "HIL run: $(( $(date +%s) - start )) s wall"
cat "$out/controller.log"
tail -n 8 "$out/drives.log"

python3 scripts/hil_check.py
grep -h "stop sent" out/hil/controller.log out/hil/sigterm-controller.log
python3 scripts/dbc_check.py crates/canproto/odrive-cansimple-0.6.dbc candump out/hil/candump.log
echo "HIL over vcan0: passed"
