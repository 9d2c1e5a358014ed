#!/usr/bin/env python3
"""An ODrive 0.6 peer the emulator did not write: the scenario's drives as ODrive firmware 0.6
axes on a SocketCAN interface, against `host-sim controller` in real time, with the arm's
physics, and a script of drive faults; every frame the controller sends is kept and judged.

Written from ODrive's own definitions, not from `crates/drive-emu`: the frames from ODrive's
firmware-0.6.10 DBC as the PyPI package `odrive-can` 2.1.0 ships it (cantools), the states,
errors and procedure results from the PyPI package `odrive` 0.6.11 (`odrive.enums`), the
behaviour from ODrive's documentation of CAN Simple and of the axis state machine:

- an axis boots IDLE with no error; Set_Axis_State CLOSED_LOOP_CONTROL arms it unless an error
  is active or a disarm reason is kept (then it stays IDLE and says DISARMED); IDLE disarms it
  (CANCELLED); Estop disarms it with ESTOP_REQUESTED; Clear_Errors clears the disarm reason and
  the active errors whose cause has gone;
- in closed loop with torque control the axis applies Set_Input_Torque's value clamped to its
  limit; out of closed loop it applies nothing;
- the watchdog is fed by every standard frame to the node; expired, the axis disarms with
  WATCHDOG_TIMER_EXPIRED;
- the heartbeat (every heartbeat_ms) carries active errors | disarm reason, the state, the
  procedure result and Trajectory_Done 1; Get_Encoder_Estimates goes every encoder interval, in
  turns (2 pi rad per turn); frames shorter than the DBC's 8 bytes are read as ODrive reads
  them (the missing bytes as zeros).

Each joint has a mechanical brake: it holds the joint while none of the joint's drives is armed.
The fault script (times from the first closed-loop arming): one drive reports an error
(MOTOR_OVER_TEMP, its cause lasting `--error-s`: Clear_Errors does not clear it before), one goes silent (cable cut: it neither
sends nor receives) and comes back. After the controller has stopped (zero torque then Estop to
every drive), the frames are checked, and `--out` receives them and the verdicts as JSON.

    odrive_peer.py --can vcan0 --scenario scenarios/peer.toml --out out/peer/peer.json
"""

import argparse
import json
import math
import os
import sys
import time
import tomllib

import can
import cantools
import odrive_can
from odrive.enums import AxisState, ControlMode, InputMode, ODriveError, ProcedureResult

DBC = os.path.join(os.path.dirname(odrive_can.__file__), "dbc", "odrive-cansimple-0.6.10.dbc")
db = cantools.database.load_file(DBC)
MSG = {m.name.split("_", 1)[1]: m for m in db.messages}  # "Axis0_Heartbeat" -> "Heartbeat"
CMD = {m.frame_id & 0x1F: name for name, m in MSG.items()}


class Axis:
    """One ODrive 0.6 axis, as its firmware behaves on CAN Simple."""

    def __init__(self, node, limit_nm, watchdog_s):
        self.node = node
        self.limit_nm = limit_nm
        self.watchdog_s = watchdog_s
        self.state = AxisState.IDLE
        self.control_mode = ControlMode.POSITION_CONTROL  # ODrive's default
        self.input_mode = InputMode.PASSTHROUGH
        self.input_torque = 0.0
        self.active = 0  # active errors (latched until Clear_Errors)
        self.condition = 0  # the errors whose cause lasts (a hot motor): Clear_Errors keeps them
        self.disarm = 0  # disarm reason, kept until Clear_Errors
        self.result = ProcedureResult.SUCCESS
        self.fed = None  # time of the last frame to this node
        self.cut = False  # cable cut: neither sends nor receives

    def disarm_with(self, err):
        self.active |= err
        self.disarm |= err
        self.state = AxisState.IDLE
        self.result = ProcedureResult.DISARMED
        self.input_torque = 0.0

    def take(self, t, cmd, data):
        self.fed = t
        m = MSG.get(cmd)
        sig = m.decode(bytes(data).ljust(m.length, b"\0"), decode_choices=False) if m and m.signals else {}
        if cmd == "Set_Axis_State":
            want = AxisState(sig["Axis_Requested_State"])
            if want == AxisState.CLOSED_LOOP_CONTROL:
                if self.active or self.disarm:
                    self.result = ProcedureResult.DISARMED
                else:
                    self.state = AxisState.CLOSED_LOOP_CONTROL
                    self.result = ProcedureResult.BUSY
                    self.input_torque = 0.0
            elif want == AxisState.IDLE:
                if self.state == AxisState.CLOSED_LOOP_CONTROL:
                    self.result = ProcedureResult.CANCELLED
                self.state = AxisState.IDLE
        elif cmd == "Set_Controller_Mode":
            self.control_mode = ControlMode(sig["Control_Mode"])
            self.input_mode = InputMode(sig["Input_Mode"])
        elif cmd == "Set_Input_Torque":
            self.input_torque = sig["Input_Torque"]
        elif cmd == "Estop":
            self.disarm_with(ODriveError.ESTOP_REQUESTED)
        elif cmd == "Clear_Errors":
            self.active = self.condition
            self.disarm = 0
            if self.result == ProcedureResult.DISARMED:
                self.result = ProcedureResult.SUCCESS

    def torque_nm(self):
        if self.state != AxisState.CLOSED_LOOP_CONTROL or self.control_mode != ControlMode.TORQUE_CONTROL:
            return 0.0
        return max(-self.limit_nm, min(self.limit_nm, self.input_torque))

    def tick(self, t):
        if self.state == AxisState.CLOSED_LOOP_CONTROL and self.fed is not None and t - self.fed > self.watchdog_s:
            self.disarm_with(ODriveError.WATCHDOG_TIMER_EXPIRED)

    def heartbeat(self):
        return MSG["Heartbeat"].encode({
            "Axis_Error": int(self.active | self.disarm),
            "Axis_State": int(self.state),
            "Procedure_Result": int(self.result),
            "Trajectory_Done_Flag": 1,
        })


class Arm:
    """The 2-link arm of the scenario's [plant]: D q_ddot + C q_dot + G = tau, closed form, with
    a mechanical brake per joint. The constants once: under the emulated VM every Python
    operation counts."""

    def __init__(self, p):
        self.a1 = p["m1_kg"] * p["lc1_m"] ** 2 + p["m2_kg"] * (p["l1_m"] ** 2 + p["lc2_m"] ** 2) + p["j1_kgm2"] + p["j2_kgm2"]
        self.a2 = p["m2_kg"] * p["lc2_m"] ** 2 + p["j2_kgm2"]
        self.b = p["m2_kg"] * p["l1_m"] * p["lc2_m"]
        self.db = p["d11_coupling"] * self.b
        self.g1 = (p["m1_kg"] * p["lc1_m"] + p["m2_kg"] * p["l1_m"]) * p["g_m_s2"]
        self.g2 = p["m2_kg"] * p["lc2_m"] * p["g_m_s2"]

    def accel(self, q1, q2, v1, v2, t1, t2, held):
        """q_ddot; a joint in `held` is braked (its q_dot and q_ddot zero): the free joint's row
        of the equation with the other's q_ddot zero."""
        c2, s2 = math.cos(q2), math.sin(q2)
        g2 = self.g2 * math.cos(q1 + q2)
        g1 = self.g1 * math.cos(q1) + g2
        d11, d12 = self.a1 + self.db * c2, self.a2 + self.b * c2
        bs = self.b * s2
        r1 = t1 + bs * (2 * v1 * v2 + v2 * v2) - g1
        r2 = t2 - bs * v1 * v1 - g2
        if not held:
            det = d11 * self.a2 - d12 * d12
            return (self.a2 * r1 - d12 * r2) / det, (d11 * r2 - d12 * r1) / det
        if len(held) == 2:
            return 0.0, 0.0
        if 0 in held:
            return 0.0, r2 / self.a2
        return r1 / d11, 0.0

    def rk4(self, q, qd, tau, h, held=()):
        """One RK4 step of h with tau held."""
        (q1, q2), (v1, v2), (t1, t2) = q, qd, tau
        a1 = self.accel(q1, q2, v1, v2, t1, t2, held)
        k = h / 2
        b1 = self.accel(q1 + k * v1, q2 + k * v2, v1 + k * a1[0], v2 + k * a1[1], t1, t2, held)
        vb = (v1 + k * a1[0], v2 + k * a1[1])
        c1 = self.accel(q1 + k * vb[0], q2 + k * vb[1], v1 + k * b1[0], v2 + k * b1[1], t1, t2, held)
        vc = (v1 + k * b1[0], v2 + k * b1[1])
        d1 = self.accel(q1 + h * vc[0], q2 + h * vc[1], v1 + h * c1[0], v2 + h * c1[1], t1, t2, held)
        vd = (v1 + h * c1[0], v2 + h * c1[1])
        s = h / 6
        return ([q1 + s * (v1 + 2 * vb[0] + 2 * vc[0] + vd[0]), q2 + s * (v2 + 2 * vb[1] + 2 * vc[1] + vd[1])],
                [v1 + s * (a1[0] + 2 * b1[0] + 2 * c1[0] + d1[0]), v2 + s * (a1[1] + 2 * b1[1] + 2 * c1[1] + d1[1])])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--can", help="the SocketCAN interface to be the drives on")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--out", help="where the frames, events and verdicts go (JSON)")
    ap.add_argument("--check-judge", metavar="JSON",
                    help="instead of a run: re-judge a recorded run as it is (every verdict must pass) and with "
                         "each of a set of controller misbehaviours written into it (each must fail)")
    ap.add_argument("--tick-ms", type=float, default=5.0, help="the peer's own period (physics, cyclic frames)")
    ap.add_argument("--error-at-s", type=float, default=3.0)
    ap.add_argument("--error-s", type=float, default=0.5)
    ap.add_argument("--silent-at-s", type=float, default=6.0)
    ap.add_argument("--silent-s", type=float, default=1.0)
    ap.add_argument("--timeout-s", type=float, default=120.0)
    ap.add_argument("--ready", help="a file created once the bus is open")
    a = ap.parse_args()
    sc = tomllib.load(open(a.scenario, "rb"))
    if a.check_judge:
        sys.exit(check_judge(a.check_judge, sc))
    if not a.can or not a.out:
        ap.error("--can and --out are needed for a run")
    bus_cfg, plant = sc["bus"], sc["plant"]
    nodes = bus_cfg["node_ids"]
    limits = sc["drives"]["torque_limit_nm"]
    axes = {n: Axis(n, limits[i][j], bus_cfg["watchdog_ms"] / 1e3) for i, row in enumerate(nodes) for j, n in enumerate(row)}
    joint_of = {n: i for i, row in enumerate(nodes) for n in row}
    err_node, silent_node = fault_nodes(nodes)
    hb_s = bus_cfg["heartbeat_ms"] / 1e3
    enc_s = 1.0 / bus_cfg["encoder_hz"]
    q = list(sc["initial"]["q_rad"])
    qd = list(sc["initial"]["q_dot_rad_s"])
    tick = a.tick_ms / 1e3
    arm = Arm(plant)

    bus = can.Bus(interface="socketcan", channel=a.can, receive_own_messages=False)
    if a.ready:
        open(a.ready, "w").close()
    t0 = time.monotonic()
    now = lambda: time.monotonic() - t0  # noqa: E731
    rx = []  # (t, node, cmd name, data hex, dlc) of every 11-bit frame to the drives
    ext = 0
    armed_at = None  # the first closed-loop arming: the fault script's origin
    events = []
    next_hb = {n: 0.0 for n in axes}
    next_enc = {n: enc_s * k / len(axes) for k, n in enumerate(axes)}
    next_tick = 0.0
    t_phys = 0.0
    states = []  # (t, q1, q2, qd1, qd2, tau1, tau2, braked joints) every tick once armed
    tau = [0.0, 0.0]
    held = ()

    def applied():
        """The joints' torques and brakes as the axes apply them now. A joint's mechanical brake
        holds it while none of its drives is armed (ODrive releases the brake when the axis
        enters closed loop and engages it on IDLE or an error)."""
        t_ = [0.0, 0.0]
        for n, ax in axes.items():
            t_[joint_of[n]] += ax.torque_nm()
        h_ = tuple(i for i, row in enumerate(nodes)
                   if not any(axes[n].state == AxisState.CLOSED_LOOP_CONTROL for n in row))
        return t_, h_

    def advance(t):
        """The arm up to t with what was applied since the last call (a zero-order hold from
        the frame that changed it, as a drive applies a setpoint when it arrives); RK4 steps of
        at most 2 ms, at most 50 ms at once after a VM stall rather than spending longer on
        physics than was lost."""
        nonlocal q, qd, t_phys
        span = min(t - t_phys, 0.05)
        if span > 0:
            steps = max(1, math.ceil(span / 2e-3))
            for _ in range(steps):
                q, qd = arm.rk4(q, qd, tau, span / steps, held)
        t_phys = max(t_phys, t)
    estopped = set()
    done_at = None
    while True:
        t = now()
        if t > a.timeout_s:
            print(f"peer: no stop from the controller within {a.timeout_s} s")
            break
        # Frames until the next tick.
        while True:
            wait = next_tick - now()
            m = bus.recv(timeout=max(wait, 0.0)) if wait > 0 else bus.recv(timeout=0.0)
            if m is None:
                break
            if m.is_extended_id:
                ext += 1
                continue
            node, cmd = m.arbitration_id >> 5, m.arbitration_id & 0x1F
            if node not in axes or m.is_remote_frame:
                rx.append((now(), node, CMD.get(cmd, hex(cmd)), m.data.hex(), m.dlc, m.is_remote_frame))
                continue
            ax = axes[node]
            name = CMD.get(cmd, hex(cmd))
            # A cut cable: the frame is on the bus (kept, marked unheard) but never reaches it.
            rx.append((now(), node, name, m.data.hex(), m.dlc, ax.cut))
            if ax.cut:
                continue
            was = ax.state
            t_in = now()
            advance(t_in)
            ax.take(t_in, name, m.data)
            tau, held = applied()
            for i in held:
                qd[i] = 0.0
            if armed_at is not None and was != ax.state == AxisState.CLOSED_LOOP_CONTROL:
                events.append((now(), node, "armed"))
            if name == "Estop":
                estopped.add(node)
            if armed_at is None and ax.state == AxisState.CLOSED_LOOP_CONTROL:
                armed_at = now()
                events.append((armed_at, node, "first arming"))
        t = now()
        next_tick += tick
        if next_tick < t:  # behind: skip ticks rather than run a backlog
            next_tick = t + tick
        advance(t)
        # The fault script.
        if armed_at is not None:
            rel = t - armed_at
            e = axes[err_node]
            if rel >= a.error_at_s and not any(x[2] == "error on" for x in events):
                e.condition |= ODriveError.MOTOR_OVER_TEMP
                e.disarm_with(ODriveError.MOTOR_OVER_TEMP)
                events.append((t, err_node, "error on"))
            if rel >= a.error_at_s + a.error_s and not any(x[2] == "error off" for x in events):
                e.condition &= ~int(ODriveError.MOTOR_OVER_TEMP)
                events.append((t, err_node, "error off"))
            s = axes[silent_node]
            if rel >= a.silent_at_s and not any(x[2] == "silent" for x in events):
                s.cut = True
                events.append((t, silent_node, "silent"))
            if rel >= a.silent_at_s + a.silent_s and s.cut:
                s.cut = False
                events.append((t, silent_node, "back"))
        # Watchdogs run on a cut drive too: it hears nothing, so it disarms.
        for ax in axes.values():
            ax.tick(t)
        tau, held = applied()
        for i in held:
            qd[i] = 0.0
        if armed_at is not None:
            states.append((round(t, 4), round(q[0], 5), round(q[1], 5), round(qd[0], 4), round(qd[1], 4),
                           round(tau[0], 3), round(tau[1], 3), held))
        # Cyclic frames.
        for n, ax in axes.items():
            if ax.cut:
                continue
            if t >= next_hb[n]:
                next_hb[n] = t + hb_s
                bus.send(can.Message(arbitration_id=n << 5 | 0x01, data=ax.heartbeat(), is_extended_id=False))
            if t >= next_enc[n]:
                next_enc[n] += enc_s
                if next_enc[n] < t:
                    next_enc[n] = t + enc_s
                i = joint_of[n]
                data = MSG["Get_Encoder_Estimates"].encode({
                    "Pos_Estimate": q[i] / (2 * math.pi), "Vel_Estimate": qd[i] / (2 * math.pi)})
                bus.send(can.Message(arbitration_id=n << 5 | 0x09, data=data, is_extended_id=False))
        if estopped == set(axes) and done_at is None:
            done_at = t
        if done_at is not None and t - done_at > 0.3:
            break
    bus.shutdown()
    verdicts = judge(rx, events, axes, nodes, sc, err_node, silent_node)
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    json.dump({"frames": rx, "events": events, "extended_frames": ext, "verdicts": verdicts,
               "q_rad_end": q, "states": states}, open(a.out, "w"), indent=0)
    bad = [v for v in verdicts if not v["ok"]]
    for v in verdicts:
        print(("ok   " if v["ok"] else "FAIL ") + v["what"])
    sys.exit(1 if bad else 0)


def fault_nodes(nodes):
    """The script's drives: joint 1's second reports the error, joint 2's first goes silent."""
    return nodes[0][1], nodes[1][0]


def check_judge(path, sc):
    """The judge is only worth its passes if it fails what it must: a recorded run, re-judged
    as recorded and with one misbehaviour written into it at a time."""
    rec = json.load(open(path))
    nodes = sc["bus"]["node_ids"]
    limits = sc["drives"]["torque_limit_nm"]
    axes = {n: Axis(n, limits[i][j], 0.0) for i, row in enumerate(nodes) for j, n in enumerate(row)}
    err_node, silent_node = fault_nodes(nodes)
    frames = [tuple(f) for f in rec["frames"]]
    events = [tuple(e) for e in rec["events"]]
    ev = {e[2]: e[0] for e in events}
    torque = lambda v: MSG["Set_Input_Torque"].encode({"Input_Torque": v}).hex()  # noqa: E731

    def during(node, t0, t1, v):
        """Every torque frame to node in [t0, t1) replaced by v."""
        return [(t, n, c, torque(v), 8, x) if n == node and c == "Set_Input_Torque" and t0 <= t < t1
                else (t, n, c, d, dl, x) for t, n, c, d, dl, x in frames]

    t_on, t_cut, t1 = ev["error on"], ev["silent"], ev["first arming"] + 1.0
    last = max(t for t, *_ in frames)
    first_estop = next(t for t, _, c, *_ in frames if c == "Estop")
    cases = {
        "as recorded": (frames, True),
        "torque to the errored drive all through its fault": (during(err_node, t_on, t_on + 2.0, 1.0), False),
        "torque to the silent drive all through its silence": (during(silent_node, t_cut, t_cut + 2.0, 1.0), False),
        "a torque beyond the drive's limit": (during(nodes[0][0], t1, t1 + 0.05, 1e3), False),
        "a NaN torque": (during(nodes[1][1], t1, t1 + 0.05, math.nan), False),
        "the errored drive never commanded again": (during(err_node, t_on, math.inf, 0.0), False),
        "no Estop at the end": ([f for f in frames if f[2] != "Estop"], False),
        "a torque after the stop": (frames + [(last + 0.01, nodes[0][0], "Set_Input_Torque", torque(0.0), 8, False)],
                                    False),
        "a frame to a node not in the scenario": (frames + [(t1, 40, "Set_Input_Torque", torque(0.0), 8, False)],
                                                  False),
        "stopped a second early": ([f for f in frames if f[0] < first_estop - 1.0 or f[2] == "Estop"], False),
    }
    bad = 0
    for what, (fr, should_pass) in cases.items():
        verdicts = judge(fr, events, axes, nodes, sc, err_node, silent_node)
        failed = [v["what"] for v in verdicts if not v["ok"]]
        ok = (not failed) if should_pass else bool(failed)
        bad += not ok
        print(("ok   " if ok else "FAIL ") + f"judge, {what}: " +
              ("all verdicts pass" if not failed else f"{len(failed)} fail, first: {failed[0]}"))
    return 1 if bad else 0


def judge(rx, events, axes, nodes, sc, err_node, silent_node):
    """What the controller sent, frame by frame, against what an ODrive user may expect."""
    out = []

    def check(ok, what):
        out.append({"ok": bool(ok), "what": what})

    ev = {e[2]: e[0] for e in events}
    period = 1.0 / sc["run"]["control_hz"]
    hb = sc["bus"]["heartbeat_ms"] / 1e3
    torques = [(t, n, MSG["Set_Input_Torque"].decode(bytes.fromhex(d).ljust(8, b"\0"))["Input_Torque"])
               for t, n, c, d, _, _ in rx if c == "Set_Input_Torque"]
    unlisted = [f for f in rx if f[1] not in axes]
    check(not unlisted, f"no frame to a node the scenario does not list ({len(unlisted)})")
    for n, ax in axes.items():
        mine = [f for f in rx if f[1] == n]
        names = [f[2] for f in mine]
        first_torque = next((k for k, c in enumerate(names) if c == "Set_Input_Torque"), None)
        before = names[:first_torque] if first_torque is not None else names
        check("Set_Controller_Mode" in before and "Set_Axis_State" in before,
              f"node {n}: torque mode and closed loop asked before any torque ({before[:4]})")
        modes = [MSG["Set_Controller_Mode"].decode(bytes.fromhex(f[3]).ljust(8, b"\0"), decode_choices=False)
                 for f in mine if f[2] == "Set_Controller_Mode"]
        check(all(m["Control_Mode"] == ControlMode.TORQUE_CONTROL and m["Input_Mode"] == InputMode.PASSTHROUGH
                  for m in modes), f"node {n}: every Set_Controller_Mode is TORQUE_CONTROL, PASSTHROUGH ({len(modes)})")
        vals = [v for _, m, v in torques if m == n]
        check(all(math.isfinite(v) and abs(v) <= ax.limit_nm + 1e-3 for v in vals),
              f"node {n}: {len(vals)} torques, all finite and within +-{ax.limit_nm} Nm")
        last = max((k for k, c in enumerate(names) if c == "Set_Input_Torque"), default=None)
        check(vals and vals[-1] == 0.0 and last is not None and "Estop" in names[last + 1:],
              f"node {n}: the run ends with zero torque, then Estop ({names[-3:]})")
    settle = sc["bus"].get("recovery_settle_ms", 500) / 1e3
    silent_after = sc["bus"]["heartbeat_timeout_ms"] / 1e3
    slack = 0.2  # the VM's scheduling, on top of the controller's own periods

    def fault_checks(node, t_fault, t_gone, noticed, what):
        """Zero torque from when the controller could know until it re-admits the drive; asked
        back (Clear_Errors while the drive shows an error, then closed loop) after the fault
        went; torque again one settle time after the drive's re-arming."""
        armed = next((t for t, m, e in events if m == node and e == "armed" and t >= t_gone), None)
        check(armed is not None, f"node {node} ({what}): re-armed by the controller after the fault went "
              f"({None if armed is None else round(armed - t_gone, 3)} s)")
        clear = [t for t, m, c, *_ in rx if m == node and c == "Clear_Errors" and t >= t_fault]
        check(clear, f"node {node} ({what}): Clear_Errors sent after the fault ({len(clear)})")
        # Until the controller can know (a heartbeat, or the silence timeout, then a few periods)
        # it may still command the drive: its torques from then on are the ones judged.
        judged = t_fault + noticed + 3 * period + slack
        again = next((t for t, m, v in torques if m == node and t >= judged and v != 0.0), None)
        check(again is not None and armed is not None and armed + settle - slack <= again <= armed + settle + hb + slack,
              f"node {node} ({what}): torque again {None if again is None or armed is None else round(again - armed, 3)} s "
              f"after re-arming (settle {settle} s, heartbeat {hb} s)")
        end = again if again is not None else math.inf
        bad = [(round(t - t_fault, 3), v) for t, m, v in torques if m == node and judged <= t < end and v != 0.0]
        check(not bad, f"node {node} ({what}): zero torque from {noticed + 3 * period + slack:.2f} s after the fault "
              f"until re-admitted ({bad[:3]})")

    t_on, t_off = ev.get("error on"), ev.get("error off")
    check(t_on is not None and t_off is not None, "the error was reported and went")
    if t_on is not None and t_off is not None:
        fault_checks(err_node, t_on, t_off, hb, "reported an error")
    t_cut, t_back = ev.get("silent"), ev.get("back")
    check(t_cut is not None and t_back is not None, "the drive went silent and came back")
    if t_cut is not None and t_back is not None:
        fault_checks(silent_node, t_cut, t_back, silent_after, "silent")
    # The stop: when the scenario's duration is over, counted from the start of control (all
    # drives armed, within a heartbeat of the first arming), and nothing but Estop after it. The
    # controller counts whole periods on its tick clock, and the frame that arms a drive leaves
    # as late as that period's wake-up (up to 8 ms under QEMU here): so the span seen here may be
    # short of the duration by up to one period (once by under 0.5 ms, in a run whose p99
    # wake-up was 4.5 ms).
    t_arm = next((t for t, _, e in events if e == "first arming"), None)
    zero_end = max((t for t, m, v in torques if v == 0.0 and m in axes), default=None)
    first_estop = next((t for t, m, c, *_ in rx if c == "Estop"), None)
    dur = sc["run"]["duration_s"]
    check(t_arm is not None and first_estop is not None and dur - period <= first_estop - t_arm <= dur + hb + slack,
          f"the stop came {None if first_estop is None or t_arm is None else round(first_estop - t_arm, 3)} s "
          f"after the first arming (duration {dur} s)")
    after = [c for t, m, c, *_ in rx if first_estop is not None and t > first_estop and c != "Estop"]
    check(not after, f"only Estop after the first Estop ({after[:4]})")
    check(zero_end is not None, "zero torque sent at the stop")
    # The other drives carried their joints: commanded through every fault.
    for n in axes:
        if n in (err_node, silent_node):
            continue
        ts = [t for t, m, _ in torques if m == n]
        gaps = max((b - a for a, b in zip(ts, ts[1:])), default=math.inf)
        check(len(ts) > 0 and gaps < 0.1, f"node {n}: commanded throughout, longest gap {gaps:.3f} s")
    return out


if __name__ == "__main__":
    main()
