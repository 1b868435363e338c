"""HIL bus benchmark: ``python -m benchmarks.hil``.

Prints, for each transport available on this machine:

* the lockstep rate (periods per second) of the emulator and the controller as
  two processes, case 1 run 1 at fs = 1 kHz, no recorder, with authenticated
  frames and with ``--no-auth``;
* the real-time mode at 1 kHz: latency sensor -> command p50 / p99 / max and
  deadline misses.

Transports: the python-can-remote hub on 127.0.0.1 (always), python-can's
udp_multicast inside a private network namespace (as root, with
``unshare``), and SocketCAN vcan0 (when it exists).  A benchmark, not a test:
the figures depend on the machine and on its load.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ppaftc.hil.bus import hub_available, hub_channel, start_hub, stop_process, vcan_exists
from ppaftc.hil.nodes import load_emulator_result
from ppaftc.hil.secoc import SessionKey, write_key_file

CLI = [sys.executable, "-m", "ppaftc.discrete.cli", "hil"]
UDP_GROUP = "239.74.163.2"
NAMESPACE_SETUP = ("ip link set lo up; ip link set lo multicast on; "
                   "ip route add 224.0.0.0/4 dev lo")


def session(bus_args: list[str], mode: str, duration_s: float, auth: bool = True, run: int = 1,
            node_args: tuple[str, ...] = (), controller_args: tuple[str, ...] = ()):
    """One emulator + controller session of case 1: (the emulator's record, the
    controller's counters).  ``bus_args`` may carry ``--rt-priority N`` too; ``auth``:
    authenticated frames (a fresh key); ``node_args`` go to both nodes (e.g. the drive
    flags, which both must agree on), ``controller_args`` to the controller (--arith)."""
    with tempfile.TemporaryDirectory() as tmp:
        trace, stats = Path(tmp) / "emu.npz", Path(tmp) / "ctrl.json"
        if auth:
            key = Path(tmp) / "session.key"
            write_key_file(key, SessionKey.fresh())
            bus_args = [*bus_args, "--key-file", str(key)]
        else:
            bus_args = [*bus_args, "--no-auth"]
        case = ["--case", "1", "--run", str(run), *bus_args, *node_args]
        ctrl = subprocess.Popen([*CLI, "controller", *case, *controller_args,
                                 "--stats", str(stats)])
        emu = subprocess.run([*CLI, "emulator", *case, "--mode", mode,
                              "--duration", str(duration_s), "--trace", str(trace)],
                             capture_output=True, text=True)
        try:
            ctrl.wait(10)
        except subprocess.TimeoutExpired:
            stop_process(ctrl)
        if emu.returncode != 0:
            raise RuntimeError(emu.stderr.strip())
        return load_emulator_result(trace), json.loads(stats.read_text())


def run_pair(bus_args: list[str], mode: str, duration_s: float, auth: bool = True) -> dict:
    """One session (case 1 run 1); the emulator's figures."""
    r, _ = session(bus_args, mode, duration_s, auth)
    lat = r.latency_s[np.isfinite(r.latency_s)] * 1e6
    return {"periods": len(r.t), "wall_s": round(r.wall_s, 3),
            "periods_per_s": round(len(r.t) / r.wall_s, 1),
            "latency_p50_us": round(float(np.percentile(lat, 50)), 1) if lat.size else None,
            "latency_p99_us": round(float(np.percentile(lat, 99)), 1) if lat.size else None,
            "latency_max_us": round(float(lat.max()), 1) if lat.size else None,
            "deadline_misses": r.counts.deadline_misses,
            "watchdog_trips": r.counts.watchdog_trips}


def measure(bus_args: list[str], lockstep_s: float, realtime_s: float) -> dict:
    out = {"lockstep": run_pair(bus_args, "lockstep", lockstep_s),
           "lockstep_no_auth": run_pair(bus_args, "lockstep", lockstep_s, auth=False)}
    if realtime_s > 0:
        out["realtime"] = run_pair(bus_args, "realtime", realtime_s)
    return out


def udp_in_namespace(lockstep_s: float, realtime_s: float, priority: list[str]) -> dict | None:
    """Runs this module inside ``unshare -n`` (root only): multicast stays in it."""
    if os.geteuid() != 0 or shutil.which("unshare") is None or shutil.which("ip") is None:
        return None
    inner = (f"{NAMESPACE_SETUP}; exec {sys.executable} -m benchmarks.hil --inner-udp "
             f"--lockstep-s {lockstep_s} --realtime-s {realtime_s} {' '.join(priority)}")
    r = subprocess.run(["unshare", "-n", "sh", "-c", inner], capture_output=True, text=True)
    if r.returncode != 0:
        print(f"udp_multicast in a namespace failed: {r.stderr.strip()[-300:]}", file=sys.stderr)
        return None
    return json.loads(r.stdout.strip().splitlines()[-1])


def run_all(lockstep_s: float, realtime_s: float, rt_priority: int | None = None) -> dict:
    results = {}
    priority = ["--rt-priority", str(rt_priority)] if rt_priority else []
    if hub_available():
        hub, port = start_hub(rt_priority=rt_priority)
        try:
            results["remote hub (127.0.0.1)"] = measure(
                ["-i", "remote", "-c", hub_channel(port), *priority], lockstep_s, realtime_s)
        finally:
            stop_process(hub)
    udp = udp_in_namespace(lockstep_s, realtime_s, priority)
    if udp is not None:
        results["udp_multicast (private netns)"] = udp
    if vcan_exists():
        results["socketcan vcan0"] = measure(["-i", "socketcan", "-c", "vcan0", *priority],
                                             lockstep_s, realtime_s)
    return results


def collect(quick: bool = False) -> list[tuple[str, float | None, str]]:
    """Rows for ``python -m benchmarks``: (figure, value, unit).  ``quick``: a short
    lockstep run per transport and no real-time session."""
    rows = []
    for transport, r in run_all(1.0 if quick else 5.0, 0.0 if quick else 20.0).items():
        rows.append((f"HIL lockstep, {transport}", r["lockstep"]["periods_per_s"], "periods/s"))
        rt = r.get("realtime")
        if rt:
            rows.append((f"HIL real time 1 kHz, {transport}: latency p50", rt["latency_p50_us"], "us"))
            rows.append((f"HIL real time 1 kHz, {transport}: latency p99", rt["latency_p99_us"], "us"))
            rows.append((f"HIL real time 1 kHz, {transport}: deadline misses",
                         rt["deadline_misses"], "periods"))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.hil", description=__doc__.split("\n\n")[0])
    p.add_argument("--lockstep-s", type=float, default=5.0, help="plant seconds in lockstep")
    p.add_argument("--realtime-s", type=float, default=20.0,
                   help="seconds in real time at 1 kHz (0: skip)")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="run the nodes and the hub at SCHED_FIFO priority N (root)")
    p.add_argument("--inner-udp", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    priority = ["--rt-priority", str(args.rt_priority)] if args.rt_priority else []
    if args.inner_udp:   # inside the namespace: one JSON line for the caller
        print(json.dumps(measure(["-i", "udp_multicast", "-c", UDP_GROUP, *priority],
                                 args.lockstep_s, args.realtime_s)))
        return 0
    print(f"load average before: {os.getloadavg()[0]:.2f}; SCHED_FIFO priority: "
          f"{args.rt_priority or 'none'}")
    results = run_all(args.lockstep_s, args.realtime_s, args.rt_priority)
    print(f"{'transport':<32} {'lockstep periods/s':>18} {'no-auth':>8} {'RT p50 us':>10} "
          f"{'RT p99 us':>10} {'RT max us':>10} {'RT misses':>10}")
    for transport, r in results.items():
        rt = r.get("realtime") or {}
        print(f"{transport:<32} {r['lockstep']['periods_per_s']:>18} "
              f"{r['lockstep_no_auth']['periods_per_s']:>8} "
              f"{rt.get('latency_p50_us', '-')!s:>10} {rt.get('latency_p99_us', '-')!s:>10} "
              f"{rt.get('latency_max_us', '-')!s:>10} "
              f"{rt.get('deadline_misses', '-')!s:>10}")
    print("classic CAN ceiling: ~3,700 periods/s at 1 Mbit/s (two 8-byte frames per period)")
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
