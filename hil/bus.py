"""Which python-can bus the HIL processes use, and the loopback hub.

Resolution, first match wins: the ``-i/--interface`` and ``-c/--channel``
flags, then python-can's own configuration (``can.rc``, the ``CAN_INTERFACE``
/ ``CAN_CHANNEL`` environment variables, ``~/can.conf`` / ``~/.canrc``), then
the default: SocketCAN ``vcan0`` when that interface exists, otherwise the
python-can-remote hub on 127.0.0.1 (docs/hil.md).

A SocketCAN socket gets a receive buffer sized for the bus's frame rate (the
kernel default of about 200 KiB drops frames of a burst), and its drop count
can be read back (``socket_drops``).
"""
from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import can

from ppaftc.discrete.errors import ParameterError

HUB_HOST = "127.0.0.1"
HUB_DEFAULT_PORT = 54701      # python-can-remote's default port

# Linux socket options Python's socket module does not name (asm-generic
# values, those of x86 and arm).
SO_RCVBUFFORCE = 33           # SO_RCVBUF beyond net.core.rmem_max (CAP_NET_ADMIN)
SO_MEMINFO = 55               # struct of u32 counters; index 8 is sk_drops
SK_MEMINFO_DROPS = 8
# What one queued CAN frame costs in a socket's receive buffer (skb truesize,
# measured on Linux 6.1: 768 bytes for a classic frame; an FD frame is larger).
RCVBUF_BYTES_PER_FRAME = 1024
# Frames per control period the whole bus carries at most: sensor, command,
# their lockstep retries, the telemetry burst and the heartbeats.
FRAMES_PER_PERIOD = 4
# How long a receiver may stall (preempted, or writing a log) while the bus
# runs on at full rate, before its socket starts to drop.
RCVBUF_HOLD_S = 1.0


@dataclass(frozen=True)
class BusSpec:
    interface: str
    channel: str
    options: dict = field(default_factory=dict)
    # True when nothing was configured and the default hub is meant: the
    # launcher then starts one of its own on a free port.
    default_hub: bool = False

    def describe(self) -> str:
        return f"{self.interface} on {self.channel}"


def hub_channel(port: int) -> str:
    return f"ws://{HUB_HOST}:{port}/"


def vcan_exists(name: str = "vcan0") -> bool:
    return Path("/sys/class/net", name).exists()


def resolve_bus(interface: str | None = None, channel: str | None = None) -> BusSpec:
    given = {k: v for k, v in (("interface", interface), ("channel", channel)) if v}
    try:
        config = can.util.load_config(config=given)
    except can.CanInterfaceNotImplementedError as exc:
        if given.get("interface") or "Unknown interface type \"None\"" not in str(exc):
            raise ParameterError(f"bus configuration: {exc}") from None
        config = None
    if config is None or config.get("interface") is None:
        if channel:
            raise ParameterError("a channel was given without an interface (-i)")
        if vcan_exists():
            return BusSpec("socketcan", "vcan0")
        return BusSpec("remote", hub_channel(HUB_DEFAULT_PORT), default_hub=True)
    options = {k: v for k, v in config.items() if k not in ("interface", "channel") and v is not None}
    if config.get("channel") is None:
        raise ParameterError(f"interface {config['interface']} needs a channel (-c)")
    return BusSpec(str(config["interface"]), str(config["channel"]), options)


def open_bus(spec: BusSpec, fd: bool = False, accept_ids=None,
             fs_hz: float | None = None) -> can.BusABC:
    """The bus of ``spec``; ``fd``: CAN FD frames (the authenticated frames are FD);
    ``accept_ids``: acceptance filters, as a CAN controller's, so that other IDs
    never reach the receiver (in the kernel for SocketCAN, in the hub for the
    remote interface, in python-can for the others); with ``fs_hz``, a SocketCAN
    socket's receive buffer holds ``RCVBUF_HOLD_S`` of the bus's traffic at that
    sample rate."""
    options = spec.options | ({"fd": True} if fd else {})
    if accept_ids is not None:
        options["can_filters"] = [{"can_id": i, "can_mask": 0x7FF, "extended": False}
                                  for i in sorted(accept_ids)]
    try:
        bus = can.Bus(interface=spec.interface, channel=spec.channel, **options)
    except Exception as exc:  # every backend raises its own kind
        hint = (" (start a hub: python -m ppaftc.hil.hub --port PORT, or let `ppaftc hil run` start one)"
                if spec.interface == "remote" else "")
        raise ParameterError(f"cannot open the CAN bus {spec.describe()}: {exc}{hint}") from None
    sock = _raw_socket(bus)
    if sock is not None and fs_hz is not None:
        set_receive_buffer(sock, receive_buffer_bytes(fs_hz))
    return bus


def receive_buffer_bytes(fs_hz: float) -> int:
    return int(fs_hz * FRAMES_PER_PERIOD * RCVBUF_HOLD_S * RCVBUF_BYTES_PER_FRAME)


def set_receive_buffer(sock: socket.socket, size: int) -> int:
    """Grow (never shrink) the receive buffer to ``size`` bytes; returns the size
    the kernel reports (twice the request, for its bookkeeping).  SO_RCVBUFFORCE
    passes net.core.rmem_max with CAP_NET_ADMIN; without it SO_RCVBUF is capped
    there."""
    current = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    if 2 * size > current:
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, size)
        except OSError:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def _raw_socket(bus) -> socket.socket | None:
    """The kernel socket under a python-can SocketCAN bus (through a FaultyBus), else None."""
    inner = getattr(bus, "bus", bus)
    sock = getattr(inner, "socket", None)
    return sock if isinstance(inner, can.BusABC) and isinstance(sock, socket.socket) else None


def socket_drops(bus) -> int | None:
    """Frames the kernel dropped because this bus's SocketCAN socket was full
    (sk_drops, read with SO_MEMINFO; python-can's recvmsg has no room for the
    SO_RXQ_OVFL ancillary data).  None for other interfaces."""
    sock = _raw_socket(bus)
    if sock is None or sock.fileno() < 0:
        return None
    info = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * (SK_MEMINFO_DROPS + 1))
    return int.from_bytes(info[4 * SK_MEMINFO_DROPS:4 * (SK_MEMINFO_DROPS + 1)], sys.byteorder)


def spawn_child(argv: list[str]) -> subprocess.Popen:
    """A child of the launcher in its own session: a terminal's Ctrl-C then
    reaches only the launcher, which stops its children in order (and keeps
    what they recorded)."""
    return subprocess.Popen(argv, stdin=subprocess.DEVNULL, start_new_session=True)


def bus_errors() -> tuple[type, ...]:
    """What a bus raises when it goes away under a node (hub gone, link down)."""
    errors: list[type] = [can.CanError, OSError]
    try:
        from can_remote.websocket import WebsocketClosed
        errors.append(WebsocketClosed)
    except ImportError:
        pass
    return tuple(errors)


def close_bus(bus) -> None:
    """Shut a bus down; one whose other end is already gone has nothing to close."""
    try:
        bus.shutdown()
    except bus_errors():
        inner = getattr(bus, "bus", bus)          # a FaultyBus wraps the real one
        if isinstance(inner, can.BusABC):
            can.BusABC.shutdown(inner)            # mark it closed: no second try at exit


def hub_available() -> bool:
    try:
        import can_remote  # noqa: F401
    except ImportError:
        return False
    return True


def python_module(module: str, *args: str) -> list[str]:
    """argv of a child process that runs ``python -m module args``.  -P: a directory
    named like one of our packages (say --out ppaftc) in the working directory must not
    shadow it."""
    return [sys.executable, "-P", "-m", module, *args]


def start_hub(port: int = 0, timeout_s: float = 15.0,
              rt_priority: int | None = None) -> tuple[subprocess.Popen, int]:
    """A python-can-remote hub (a virtual bus shared by its clients) as a child
    process bound to 127.0.0.1; returns once it listens, with the port it bound
    (port 0: the system picks a free one, so no other process can take it between
    a choice and the bind)."""
    if not hub_available():
        raise ParameterError("python-can-remote is not installed (pip install python-can-remote)")
    argv = python_module("ppaftc.hil.hub", "--port", str(port), "--parent", str(os.getpid()))
    if rt_priority:
        argv += ["--rt-priority", str(rt_priority)]
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            start_new_session=True)
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if ready else b""
    if line.strip().isdigit():
        return proc, int(line)
    stop_process(proc)
    if proc.returncode not in (None, 0, -signal.SIGTERM):
        raise ParameterError(f"the CAN hub exited at start (code {proc.returncode})")
    raise ParameterError(f"the CAN hub did not start within {timeout_s:g} s")


def stop_process(proc: subprocess.Popen, grace_s: float = 3.0) -> None:
    """Terminate a child, then kill it if it does not end within ``grace_s``."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
