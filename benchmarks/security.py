"""Bus-security figures: ``python -m benchmarks.security``.

Prints, on the python-can-remote hub on 127.0.0.1 (docs/protocol.md, "Threat
model"):

* the cost of authentication: µs to sign and to check one frame, and the
  bits of a classic 8-byte frame against the 16-byte CAN FD frame;
* forgery: a client without the key sends N forged frames of every DBC ID
  (random SecOC trailers, and classic frames with a correct E2E CRC) during a
  lockstep run of case 1; how many were applied, and whether y and v are
  bit-identical to ``ppaftc simulate``;
* replay: a recorded session (``hil run`` log) replayed with python-can's
  ``can.player`` onto the hub of a live ``hil run``: frames accepted, exit code;
* flood: foreign frames at a given rate (``--flood-rate``, 20,000/s) during a
  lockstep ``hil run`` of case 1, written straight to the hub's socket in
  batches by ``--flood-senders`` raw clients: the rate offered, the frames the
  recorder saw, exit code, max mu|e|, whether the run's metrics equal those
  of an unattacked run, each process's CPU, log size against its cap;
* SIGTERM to ``hil run`` at plant time 2 s: exit code, log read to the end,
  ``"interrupted"`` in the results;
* relay (``--only relay``): the frames/s each hub (``ppaftc.hil.hub`` and
  python-can-remote's own server) relays to a reader without filters while a
  raw client offers ``--flood-rate``, and the hub's CPU.

A benchmark, not a test: the rates depend on the machine and its load.
"""
from __future__ import annotations

import argparse
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np

from ppaftc.hil import protocol as P
from ppaftc.hil.bus import bus_errors, close_bus, hub_channel, start_hub, stop_process
from ppaftc.hil.e2e import e2e_crc
from ppaftc.hil.nodes import load_emulator_result
from ppaftc.hil.secoc import Authenticator, SessionKey, now_us, write_key_file
from ppaftc.discrete.scenario import load_case
from ppaftc.discrete.simulate import simulate

CLI = [sys.executable, "-m", "ppaftc.discrete.cli", "hil"]


def frame_bits(data_bytes: int, fd: bool) -> tuple[int, int]:
    """(bits without stuffing, worst case with stuff bits) of a base-ID data
    frame at one bit rate (no bit-rate switch), ISO 11898-1:2015, including
    the 3-bit interframe space."""
    if not fd:   # SOF, ID, RTR, IDE, r0, DLC, data, CRC 15, delimiters, ACK, EOF, IFS
        plain = 1 + 11 + 1 + 1 + 1 + 4 + 8 * data_bytes + 15 + 1 + 2 + 7 + 3
        stuffed_span = 1 + 11 + 3 + 4 + 8 * data_bytes + 15
        return plain, plain + (stuffed_span - 1) // 4
    crc = 17 if data_bytes <= 16 else 21
    head = 1 + 11 + 1 + 1 + 1 + 1 + 1 + 1 + 4        # SOF ID RRS IDE FDF res BRS ESI DLC
    fixed_stuff = (4 + crc) // 4 + 1                  # stuff count + CRC, one bit every 4
    plain = head + 8 * data_bytes + 4 + crc + fixed_stuff + 1 + 2 + 7 + 3
    return plain, plain + (head + 8 * data_bytes - 1) // 4


def cost_figures(n: int = 20000) -> dict:
    key = SessionKey.fresh()
    tx, rx = Authenticator(key), Authenticator(key)
    pdu = bytes(range(8))
    t0 = time.perf_counter()
    signed = [tx.sign(P.SENSOR_ID, pdu) for _ in range(n)]
    sign_us = (time.perf_counter() - t0) / n * 1e6
    msgs = [can.Message(arbitration_id=P.SENSOR_ID, is_extended_id=False, is_fd=True, data=d)
            for d in signed]
    t0 = time.perf_counter()
    ok = sum(isinstance(rx.verify(m), bytes) for m in msgs)
    verify_us = (time.perf_counter() - t0) / n * 1e6
    classic, fd = frame_bits(8, fd=False), frame_bits(16, fd=True)
    return {"sign_us": round(sign_us, 2), "verify_us": round(verify_us, 2), "verified": ok,
            "classic_8_bits": classic, "fd_16_bits": fd,
            "periods_per_s_at_1Mbit": {"classic": round(1e6 / (2 * classic[1])),
                                       "fd_16": round(1e6 / (2 * fd[1]))}}


def forged_frames(rng: np.random.Generator, count: int):
    """Every DBC ID in turn; half SecOC frames with random trailers, half classic
    frames whose E2E CRC is right (what the CRC alone would accept)."""
    ids = sorted(P.load_protocol().known_ids)
    for i in range(count):
        frame_id = ids[i % len(ids)]
        if i % 2:
            yield can.Message(arbitration_id=frame_id, is_extended_id=False, is_fd=True,
                              data=rng.integers(0, 256, 16, dtype=np.uint8).tobytes())
        else:
            raw = bytearray(rng.integers(0, 256, 8, dtype=np.uint8).tobytes())
            raw[0] = e2e_crc(frame_id, raw[1:])
            yield can.Message(arbitration_id=frame_id, is_extended_id=False, data=raw)


def _send_all(channel: str, frames, rate_hz: float | None, stop: threading.Event) -> dict:
    bus = can.Bus(interface="remote", channel=channel)
    sent, t0, ended = 0, time.monotonic(), "done"
    try:
        for msg in frames:
            if stop.is_set():
                break
            bus.send(msg)
            sent += 1
            if rate_hz:
                ahead = t0 + sent / rate_hz - time.monotonic()
                if ahead > 0:
                    time.sleep(ahead)
    except bus_errors() as exc:          # the hub went away at the end of the run
        ended = type(exc).__name__
    finally:
        close_bus(bus)
    seconds = time.monotonic() - t0
    return {"sent": sent, "seconds": round(seconds, 2), "rate_per_s": round(sent / seconds),
            "ended": ended}


IS_FD = 0x08          # python-can-remote's binary flag of a CAN FD frame


def raw_frames(ids, data: bytes = bytes(8), fd: bool = False) -> bytes:
    """Frames of ``ids`` as a client's WebSocket messages in python-can-remote's
    binary protocol (a zero mask key: the payload goes as it is), ready to write;
    ``data``: one payload for all, or a callable giving each frame's."""
    out = bytearray()
    for frame_id in ids:
        payload = data() if callable(data) else data
        body = (bytes((1,)) + struct.pack(">dIBB", 0.0, frame_id, len(payload),
                                          IS_FD if fd else 0) + payload)
        out += bytes((0x82, 0x80 | len(body))) + bytes(4) + body
    return bytes(out)


FORGED_IDS = (P.SENSOR_ID, P.EMU_STATUS_ID, P.COMMAND_ID, P.CTRL_STATUS_ID)


def forged_batch(n: int, rng: np.random.Generator) -> bytes:
    """``n`` secured frames of the nodes' own IDs with random payloads and MACs and a
    freshness 0.2 s ahead of now: inside every receiver's window and newer than any
    genuine frame, so each one costs its receiver a full MAC check."""
    wire = (now_us() + 200_000) % (1 << 24)
    return raw_frames((FORGED_IDS[i % len(FORGED_IDS)] for i in range(n)),
                      lambda: (rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
                               + wire.to_bytes(3, "little")
                               + rng.integers(0, 256, 4, dtype=np.uint8).tobytes() + b"\x01"),
                      fd=True)


def _flood_raw(channel: str, rate_hz: float, stop: threading.Event, ids=range(0x20),
               batch_s: float = 0.005, forged: bool = False) -> dict:
    """Foreign frames (``forged``: forged frames of the nodes' own IDs, made anew for
    each batch) at ``rate_hz``, written straight to the hub's socket in batches of
    ``batch_s`` (python-can's RemoteBus.send masks byte by byte in Python and tops
    out at a few thousand frames/s).  A hub that does not keep up slows the writes
    (TCP flow control): the rate reported is what the hub took."""
    bus = can.Bus(interface="remote", channel=channel)     # the handshake
    sock, ids = bus.socket, list(ids)
    per_batch = max(1, round(rate_hz * batch_s))
    rng = np.random.default_rng(11)
    batch = raw_frames(ids[i % len(ids)] for i in range(per_batch))
    sent, t0, ended = 0, time.monotonic(), "done"
    try:
        while not stop.is_set():
            sock.sendall(forged_batch(per_batch, rng) if forged else batch)
            sent += per_batch
            ahead = t0 + sent / rate_hz - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
    except OSError as exc:          # the hub went away at the end of the run
        ended = type(exc).__name__
    finally:
        close_bus(bus)
    seconds = time.monotonic() - t0
    return {"sent": sent, "seconds": round(seconds, 2), "rate_per_s": round(sent / seconds),
            "asked_per_s": rate_hz, "ended": ended}


def forgery(duration_s: float, count: int, rate_hz: float | None) -> dict:
    """Nodes by hand on a hub of our own, a forger as a third client."""
    spec = load_case(1).runs[0]
    proto = P.load_protocol()
    hub, port = start_hub()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            key, trace = Path(tmp) / "k", Path(tmp) / "emu.npz"
            write_key_file(key, SessionKey.fresh())
            bus = ["-i", "remote", "-c", hub_channel(port), "--key-file", str(key)]
            stats = Path(tmp) / "ctrl.json"
            ctrl = subprocess.Popen([*CLI, "controller", "--case", "1", *bus, "--stats", str(stats)])
            stop, out = threading.Event(), {}
            attack = threading.Thread(target=lambda: out.update(_send_all(
                hub_channel(port), forged_frames(np.random.default_rng(7), count), rate_hz, stop)))
            attack.start()
            emu = subprocess.run([*CLI, "emulator", "--case", "1", *bus, "--duration",
                                  str(duration_s), "--trace", str(trace)],
                                 capture_output=True, text=True)
            stop.set()
            attack.join()
            ctrl.wait(30)
            result = load_emulator_result(trace)
            ctrl_stats = json.loads(stats.read_text())
    finally:
        stop_process(hub)
    ref = simulate(spec.controller(1000.0), spec.plant, spec.reference, spec.x0, duration_s,
                   sensor_quantiser=proto.position, command_quantiser=proto.voltage)
    return {"forged_sent": out.get("sent"), "attack_rate_per_s": out.get("rate_per_s"),
            "emulator_exit": emu.returncode,
            "bit_identical_to_simulate": bool(np.array_equal(result.y, ref.y)
                                              and np.array_equal(result.v, ref.v)),
            "watchdog_trips": result.counts.watchdog_trips, "events": result.events,
            "rejected_emulator": {k: v for k, v in result.counts.rejected.items() if v},
            "rejected_controller": {k: v for k, v in ctrl_stats["rejected"].items() if v}}


def _launcher(args: list[str], tmp: Path) -> subprocess.Popen:
    return subprocess.Popen([*CLI, "run", "--case", "1", "--no-progress", "--json",
                             "--out", str(tmp), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _channel_of(proc: subprocess.Popen, timeout_s: float = 60.0) -> str:
    """The channel the launcher prints as soon as its bus is up."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if select.select([proc.stderr], [], [], 0.5)[0]:
            line = proc.stderr.readline()
            if line.startswith("hil run: bus remote on "):
                return line.split()[5]
    raise RuntimeError("the launcher printed no channel")


def _drain(proc: subprocess.Popen) -> tuple[str, str]:
    out, err = proc.communicate(timeout=900)
    return out, err


def _summary(report: dict) -> dict:
    bus = report.get("bus", {})
    return {"inside_funnel": report.get("inside_funnel"),
            "max_funnel_ratio": report.get("max_funnel_ratio"),
            "rejected_by_reason": {k: v for k, v in bus.get("rejected_by_reason", {}).items() if v},
            "foreign_frames": bus.get("foreign_frames"), "log_capped": bus.get("log_capped")}


def replay(duration_s: float) -> dict:
    """A lockstep run recorded, then played back at its own pace onto the hub of a
    second lockstep run: a replay that were accepted would change its numbers."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        first = subprocess.run([*CLI, "run", "--case", "1", "--duration", str(duration_s),
                                "--no-progress", "--json", "--out", str(tmp / "rec")],
                               capture_output=True, text=True)
        recorded = tmp / "rec" / "hil-case1-run1.asc"
        with can.LogReader(str(recorded)) as reader:
            n_recorded = sum(1 for _ in reader)
        live = _launcher(["--duration", str(duration_s)], tmp / "live")
        channel = _channel_of(live)
        player = subprocess.run([sys.executable, "-m", "can.player", "-i", "remote", "-c",
                                 channel, str(recorded)], capture_output=True, text=True)
        out, _ = _drain(live)
    clean = json.loads(first.stdout)
    report = json.loads(out) if out.strip() else {}
    return {"recorded_frames": n_recorded, "player_exit": player.returncode,
            "live_exit": live.returncode, **_summary(report),
            "same_max_funnel_ratio_as_unattacked_run":
                report.get("max_funnel_ratio") == clean["max_funnel_ratio"]}


ROLES = (("ppaftc.hil.hub", "hub"), ("node emulator", "emulator"), ("node controller", "controller"),
         ("hil run", "launcher (recorder)"))
_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _cpu_seconds(pid: int) -> tuple[int, float] | None:
    """(parent pid, user + system CPU seconds) of a process, None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[1]), (int(fields[11]) + int(fields[12])) * _TICK_S


def _role(pid: int) -> str | None:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmdline = f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return None
    return next((role for key, role in ROLES if key in cmdline), None)


def _sample_cpu(root: int, stop: threading.Event, every_s: float = 0.5) -> dict:
    """CPU time of the launcher ``root`` and its children, by role, while ``stop``
    is not set: what each process of the session costs under the attack (a
    process's time before the first sample or after its last is not counted)."""
    first: dict[int, float] = {}
    last: dict[int, float] = {}
    roles: dict[int, str] = {}
    me, t0 = os.getpid(), time.monotonic()
    me_first = _cpu_seconds(me)[1]
    while not stop.wait(every_s):
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            pid = int(entry)
            got = _cpu_seconds(pid)
            if got is None or (pid != root and got[0] != root):
                continue
            if pid not in roles:
                roles[pid] = _role(pid) or "other"
                first[pid] = got[1]
            last[pid] = got[1]
    wall = time.monotonic() - t0
    used: dict[str, float] = {}
    for pid, role in roles.items():
        used[role] = used.get(role, 0.0) + last[pid] - first[pid]
    used["flooder (this process)"] = _cpu_seconds(me)[1] - me_first
    return {"wall_s": round(wall, 1),
            "percent_of_one_core": {k: round(100 * v / wall) for k, v in sorted(used.items())}}


def _start_relay(kind: str) -> tuple[subprocess.Popen, int]:
    if kind == "ppaftc.hil.hub":
        return start_hub()
    with socket.socket() as s:          # python-can-remote's server takes no port 0
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "hub",
                             "-H", "127.0.0.1", "-p", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return proc, port
        except OSError:
            time.sleep(0.1)
    stop_process(proc)
    raise RuntimeError("python-can-remote's server did not start")


def relay(seconds: float, rate_hz: float) -> dict:
    """What each hub relays: a raw client offers foreign frames at ``rate_hz``
    for ``seconds``; a reader without filters (as the recorder) counts what
    reaches it, two clients with the nodes' acceptance filters (as the nodes)
    count theirs (none should arrive), and the hub's CPU is measured."""
    out = {}
    for kind in ("ppaftc.hil.hub", "can_remote"):
        proc, port = _start_relay(kind)
        channel = hub_channel(port)
        try:
            reader = can.Bus(interface="remote", channel=channel)
            nodes = [can.Bus(interface="remote", channel=channel, can_filters=[
                {"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
                for ids in (P.EMULATOR_READS, P.CONTROLLER_READS)]
            stop, counts = threading.Event(), {"reader": 0, "nodes": 0}

            def count(bus, key):
                while not stop.is_set():
                    if bus.recv(0.2) is not None:
                        counts[key] += 1
            threads = [threading.Thread(target=count, args=(reader, "reader"))]
            threads += [threading.Thread(target=count, args=(b, "nodes")) for b in nodes]
            flood_out: dict = {}
            threads.append(threading.Thread(target=lambda: flood_out.update(
                _flood_raw(channel, rate_hz, stop))))
            cpu0 = _cpu_seconds(proc.pid)[1]
            for t in threads:
                t.start()
            time.sleep(seconds)
            cpu1 = _cpu_seconds(proc.pid)[1]
            stop.set()
            for t in threads:
                t.join()
            for bus in (reader, *nodes):
                close_bus(bus)
        finally:
            stop_process(proc)
        out[kind] = {"offered_per_s": flood_out.get("rate_per_s"),
                     "reader_got_per_s": round(counts["reader"] / seconds),
                     "filtered_nodes_got": counts["nodes"],
                     "hub_cpu_percent_of_one_core": round(100 * (cpu1 - cpu0) / seconds)}
    return out


def _bus_values(log: Path) -> dict[str, dict[int, float]]:
    """y (Sensor) and v (Command) of each step as the log carries them (a lockstep
    retry repeats a step's frame with the same value)."""
    from ppaftc.hil.logtools import log_series
    series = log_series(log)
    return {name: dict(zip(series[name][0].tolist(), series[name][1].tolist()))
            for name in ("y", "v")}


def _same_on_the_bus(clean_logs: list[Path], flood_logs: list[Path]) -> dict:
    """Whether every y and v the two sessions put on the bus are the same numbers,
    compared step by step over the steps both logs hold (a capped log stops early)."""
    compared, equal = 0, True
    for a, b in zip(clean_logs, flood_logs):
        va, vb = _bus_values(a), _bus_values(b)
        for name in ("y", "v"):
            common = va[name].keys() & vb[name].keys()
            compared += len(common)
            equal &= all(va[name][k] == vb[name][k] for k in common)
            equal &= len(common) > 0
    return {"y_v_bit_identical_on_the_bus": equal and len(flood_logs) == len(clean_logs) > 0,
            "values_compared": compared}


def _plant_metrics(report: dict) -> list[dict]:
    """Each run's metrics, without what depends on the machine (timing, bus)."""
    return [{k: v for k, v in run.items() if k not in ("bus", "step_us")}
            for run in report.get("runs", [])]


def flood(duration_s: float, rate_hz: float, log_limit_mib: float, senders: int = 1,
          forged: bool = False) -> dict:
    """A lockstep ``hil run`` of case 1 without an attack, then one under a flood of
    foreign IDs (0x000-0x01F) from ``senders`` raw clients sharing ``rate_hz``, from
    the moment the bus is up to the end of the run; the flooded run's metrics must
    equal the clean run's (equal metrics of y and v: the same numbers)."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        clean = subprocess.run([*CLI, "run", "--case", "1", "--duration", str(duration_s),
                                "--no-progress", "--json", "--out", str(tmp / "clean")],
                               capture_output=True, text=True)
        live = _launcher(["--duration", str(duration_s), "--log-limit", str(log_limit_mib)],
                         tmp / "flood")
        channel = _channel_of(live)
        stop, results = threading.Event(), [{} for _ in range(senders)]
        attackers = [threading.Thread(target=lambda r=r: r.update(
            _flood_raw(channel, rate_hz / senders, stop, forged=forged))) for r in results]
        for a in attackers:
            a.start()
        cpu: dict = {}
        sampler = threading.Thread(target=lambda: cpu.update(_sample_cpu(live.pid, stop)))
        sampler.start()
        out, err = _drain(live)
        stop.set()
        for a in [*attackers, sampler]:
            a.join()
        logs = sorted((tmp / "flood").glob("*.asc"))
        sizes = [round(p.stat().st_size / 2**20, 2) for p in logs]
        same = _same_on_the_bus(sorted((tmp / "clean").glob("*.asc")), logs)
    report = json.loads(out) if out.strip() else {}
    reference = json.loads(clean.stdout) if clean.stdout.strip() else {}
    sent = sum(r.get("sent", 0) for r in results)
    seconds = max((r.get("seconds", 0) for r in results), default=0)
    runs = report.get("runs", [])
    return {"flood": {"kind": "forged frames of the nodes' IDs" if forged else "foreign IDs",
                      "senders": senders, "asked_per_s": rate_hz, "sent": sent,
                      "seconds": seconds,
                      "offered_per_s": round(sent / seconds) if seconds else None},
            "exit": live.returncode, "clean_exit": clean.returncode, **_summary(report),
            "watchdog_trips": report.get("bus", {}).get("watchdog_trips"),
            "periods_per_s": [r["bus"]["periods_per_s"] for r in runs],
            # the hub says when it had to drop frames for a client that did not read
            "hub_warnings": [line for line in err.splitlines() if "ppaftc.hil.hub" in line][:5],
            "events": [e for r in runs for e in r["bus"]["events"]],
            "cpu": cpu,
            "metrics_identical_to_unattacked_run": bool(runs) and
                _plant_metrics(report) == _plant_metrics(reference),
            **same,
            "log_mib": sizes, "log_limit_mib": log_limit_mib}


def sigterm(at_s: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        live = _launcher(["--mode", "realtime", "--duration", "10", "--log",
                          str(tmp / "t.asc")], tmp)
        _channel_of(live)
        log = tmp / "t-run1.asc"                # case 1 has two runs: one log each
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:     # ~190 bytes per FD line, 2 frames per period
            if log.exists() and log.stat().st_size > at_s * 1000 * 2 * 190:
                break
            time.sleep(0.1)
        live.send_signal(signal.SIGTERM)
        _drain(live)
        with can.LogReader(str(log)) as reader:
            frames = sum(1 for _ in reader)
        report = json.loads((tmp / "hil-case1.json").read_text())
    return {"exit": live.returncode, "log_frames_read": frames,
            "interrupted": report.get("interrupted"), "signal": report.get("signal"),
            "periods_in_results": sum(r["bus"]["periods"] for r in report.get("runs", []))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.security",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=20.0, help="plant seconds per run (20)")
    p.add_argument("--forged", type=int, default=100_000, help="forged frames (100000)")
    p.add_argument("--forge-rate", type=float, default=0.0,
                   help="forged frames/s (0: as fast as the client can)")
    p.add_argument("--flood-rate", type=float, default=20_000.0, help="foreign frames/s (20000)")
    p.add_argument("--flood-kind", choices=("foreign", "forged"), default="foreign",
                   help="flood with foreign IDs (default), or with forged frames of the "
                        "nodes' own IDs that each cost a MAC check")
    p.add_argument("--flood-senders", type=int, default=1,
                   help="flooding clients sharing --flood-rate (1)")
    p.add_argument("--log-limit", type=float, default=64.0, help="log cap of the flooded run, MiB")
    p.add_argument("--relay-seconds", type=float, default=10.0,
                   help="seconds of the relay measurement per hub (10)")
    p.add_argument("--only", choices=("cost", "forgery", "replay", "flood", "sigterm", "relay"),
                   action="append", help="run only these parts (repeatable)")
    args = p.parse_args(argv)
    parts = args.only or ["cost", "forgery", "replay", "flood", "sigterm", "relay"]
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    runs = {"cost": cost_figures,
            "forgery": lambda: forgery(args.duration, args.forged, args.forge_rate or None),
            "replay": lambda: replay(args.duration),
            "flood": lambda: flood(args.duration, args.flood_rate, args.log_limit,
                                   args.flood_senders, args.flood_kind == "forged"),
            "sigterm": lambda: sigterm(2.0),
            "relay": lambda: relay(args.relay_seconds, args.flood_rate)}
    results = {}
    for part in parts:
        results[part] = runs[part]()
        print(f"{part}: {json.dumps(results[part])}", flush=True)
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
