#!/usr/bin/env python3
"""Runs `host-sim odrive-setup`'s output (stdin) as odrivetool would, against a recording
stand-in for the drive, with the enums of ODrive's own Python package `odrive` (0.6.11; its
enums.py read from the installed package, so a misspelt mode fails here), and checks each
drive's recorded configuration against the scenario file given.

Usage: host-sim odrive-setup SCENARIO | odrive_setup_check.py SCENARIO
"""
import importlib.util
import pathlib
import sys
import tomllib


def odrive_enums():
    spec = importlib.util.find_spec("odrive")
    if spec is None or not spec.submodule_search_locations:
        sys.exit("the PyPI package odrive is not installed (pip install --no-deps odrive==0.6.11.post1)")
    path = pathlib.Path(list(spec.submodule_search_locations)[0]) / "enums.py"
    # enums.py alone: the package's __init__ pulls in USB and asyncio machinery.
    es = importlib.util.spec_from_file_location("odrive_enums", path)
    mod = importlib.util.module_from_spec(es)
    sys.modules["odrive_enums"] = mod
    es.loader.exec_module(mod)
    return mod


class Recorder:
    """Records `a.b.c = v` as {"a.b.c": v}; calls are recorded by name."""

    def __init__(self, log, prefix=""):
        object.__setattr__(self, "_log", log)
        object.__setattr__(self, "_prefix", prefix)

    def __getattr__(self, name):
        return Recorder(self._log, f"{self._prefix}{name}.")

    def __setattr__(self, name, value):
        self._log.append((f"{self._prefix}{name}", value))

    def __call__(self):
        self._log.append((self._prefix.rstrip("."), "called"))


def main():
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    scenario = tomllib.load(open(sys.argv[1], "rb"))
    enums = odrive_enums()
    text = sys.stdin.read()
    blocks = text.split("\n## ")[1:]
    nodes = [n for row in scenario["bus"]["node_ids"] for n in row]
    limits = [x for row in scenario["drives"]["torque_limit_nm"] for x in row]
    assert len(blocks) == len(nodes), f"{len(blocks)} blocks for {len(nodes)} drives"
    names = {k: getattr(enums, k) for k in ("ControlMode", "InputMode", "Protocol", "GpioMode")}
    for block, node, limit in zip(blocks, nodes, limits):
        log = []
        exec(block.split("\n", 1)[1], dict(names, odrv=Recorder(log)))
        got = dict(log)
        bus = scenario["bus"]
        want = {
            "can.config.protocol": enums.Protocol.SIMPLE,
            "can.config.baud_rate": bus["bitrate_bps"],
            "axis0.config.can.node_id": node,
            "axis0.config.can.heartbeat_msg_rate_ms": bus["heartbeat_ms"],
            "axis0.config.can.encoder_msg_rate_ms": round(1000 / bus["encoder_hz"]),
            "axis0.config.can.torques_msg_rate_ms": bus.get("torques_ms", 0),
            "axis0.config.can.error_msg_rate_ms": bus.get("error_ms", 0),
            "axis0.config.can.iq_msg_rate_ms": bus.get("iq_ms", 0),
            "axis0.config.can.temperature_msg_rate_ms": bus.get("temperature_ms", 0),
            "axis0.config.can.bus_voltage_msg_rate_ms": bus.get("bus_voltage_ms", 0),
            "axis0.config.can.powers_msg_rate_ms": bus.get("powers_ms", 0),
            "axis0.config.can.version_msg_rate_ms": 0,
            "axis0.controller.config.control_mode": enums.ControlMode.TORQUE_CONTROL,
            "axis0.controller.config.input_mode": enums.InputMode.PASSTHROUGH,
            "axis0.config.torque_soft_min": -limit,
            "axis0.config.torque_soft_max": limit,
            "axis0.config.enable_watchdog": True,
            "axis0.config.watchdog_timeout": bus["watchdog_ms"] / 1000,
            "save_configuration": "called",
        }
        for k, v in want.items():
            assert got.get(k) == v, f"node {node}: {k} = {got.get(k)!r}, expected {v!r}"
        assert log[-1] == ("save_configuration", "called"), f"node {node}: not saved last"
    print(f"odrive-setup: {len(blocks)} drives configured as the scenario says "
          f"(nodes {nodes}), every enum one of the odrive package's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
