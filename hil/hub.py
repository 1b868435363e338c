"""The loopback CAN hub: ``python -m ppaftc.hil.hub --port PORT``.

A relay that speaks python-can-remote's protocol (a WebSocket per client,
``can.binary+json.v1``), bound to 127.0.0.1 only.  Every client that connects
with ``interface='remote', channel='ws://127.0.0.1:PORT/'`` sees the frames of
every other client, like nodes on one CAN bus, in the order the hub received
them, each stamped with the hub's receive time.  A client's ``can_filters``
are applied here, as python-can-remote's own server does, so that filtered
frames never cross its socket.

Why not python-can-remote's ``RemoteServer``: it gives every client two
threads and a ``virtual`` bus, and turns each frame into a ``can.Message``,
deep-copies it once per receiver and queues it between threads; on these
2-core machines that relayed about 7,500 frames/s, so a flood of foreign
frames delayed the nodes' own frames by seconds (docs/benchmarks.md).  This
relay is one asyncio loop over picows, whose WebSocket layer (handshake,
framing, masking, ping, close) is compiled: a frame's ID is read and its bytes
go to each client whose filters accept it.  (websockets' and wsproto's layers,
in Python, cost 2-6x the CPU per relayed frame, docs/benchmarks.md.)  A client
that does not read (its send buffer past ``OUT_LIMIT_BYTES``) loses frames, as
a CAN controller whose receive FIFO overruns; the hub counts them and says so
once per client.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import signal
import struct
import sys
import threading
import time

from picows import (WSListener, WSMsgType, WSUpgradeResponse, WSUpgradeResponseWithListener,
                    ws_create_server)

from .bus import HUB_DEFAULT_PORT, HUB_HOST

log = logging.getLogger("ppaftc.hil.hub")

PROTOCOL_BINARY, PROTOCOL_JSON = "can.binary+json.v1", "can.json.v1"
BINARY_MESSAGE_TYPE = 1
# can_remote's binary message: type, then timestamp, arbitration ID, DLC, flags, data
_HEAD = struct.Struct(">dIBB")
_ID_AT, _FLAGS_AT, _DATA_AT = 9, 14, 15
_STAMP = struct.Struct(">Bd")      # the type byte and the hub's receive time
MAX_CAN_MESSAGE_BYTES = _DATA_AT + 64   # a CAN FD frame
MAX_ROUTES = 1 << 14               # cached (sender, ID) -> receivers
IS_EXTENDED_ID, IS_REMOTE_FRAME, IS_ERROR_FRAME, IS_FD, IS_BRS, IS_ESI = 1, 2, 4, 8, 16, 32
MAX_FRAME_BYTES = 1 << 20          # a WebSocket message from a client
# What a client that reads nothing may have queued before its frames are
# dropped: at 20,000 frames/s of 31 bytes, about 50 s of a flood.
OUT_LIMIT_BYTES = 32 << 20


class Filters:
    """python-can's acceptance filters (``BusABC._matches``) of one client."""

    def __init__(self, can_filters):
        self.accept_all = not can_filters
        self.exact: set[tuple[int, bool]] = set()     # (ID, extended) of mask 0x7FF / 0x1FFFFFFF
        self.general: list[tuple[int, int, bool | None]] = []
        for f in can_filters or ():
            can_id, mask = int(f["can_id"]), int(f["can_mask"])
            ext = f.get("extended")
            if ext is not None and mask in (0x7FF, 0x1FFFFFFF) and can_id <= mask:
                full = 0x1FFFFFFF if ext else 0x7FF
                if mask == full:
                    self.exact.add((can_id, bool(ext)))
                    continue
            self.general.append((can_id, mask, None if ext is None else bool(ext)))

    def match(self, arb_id: int, extended: bool) -> bool:
        if self.accept_all or (arb_id & (0x1FFFFFFF if extended else 0x7FF),
                               extended) in self.exact:
            return True
        for can_id, mask, ext in self.general:
            if ext is not None and ext != extended:
                continue
            if (can_id ^ arb_id) & mask == 0:
                return True
        return False


def binary_from_json(payload: dict) -> bytes:
    """A can.json.v1 message event as the binary message the hub relays."""
    flags = 0
    for key, bit in (("is_extended_id", IS_EXTENDED_ID), ("is_remote_frame", IS_REMOTE_FRAME),
                     ("is_error_frame", IS_ERROR_FRAME), ("is_fd", IS_FD),
                     ("bitrate_switch", IS_BRS), ("error_state_indicator", IS_ESI)):
        if payload.get(key):
            flags |= bit
    data = bytes(payload.get("data", ()))
    return (bytes((BINARY_MESSAGE_TYPE,)) + _HEAD.pack(
        float(payload.get("timestamp", 0.0)), int(payload["arbitration_id"]),
        int(payload.get("dlc", len(data))), flags) + data)


def json_from_binary(body: bytes) -> bytes:
    timestamp, arb_id, dlc, flags = _HEAD.unpack_from(body, 1)
    payload = {"timestamp": timestamp, "arbitration_id": arb_id,
               "is_extended_id": bool(flags & IS_EXTENDED_ID),
               "is_remote_frame": bool(flags & IS_REMOTE_FRAME),
               "is_error_frame": bool(flags & IS_ERROR_FRAME), "dlc": dlc,
               "data": list(body[_DATA_AT:])}
    if flags & IS_FD:
        payload |= {"is_fd": True, "bitrate_switch": bool(flags & IS_BRS),
                    "error_state_indicator": bool(flags & IS_ESI)}
    return json.dumps({"type": "message", "payload": payload})


class ProtocolError(Exception):
    """A client that does not speak python-can-remote's protocol."""


class Client(WSListener):
    """One WebSocket client of the hub (picows calls ``on_ws_*`` from the loop)."""

    def __init__(self, hub: Hub, protocol: str, name: str):
        self.hub, self.protocol, self._name = hub, protocol, name
        self.transport = None
        self.state = "bus_request"    # bus_request -> active
        self.filters = Filters(None)
        self.receive_own = False
        self.dropped = 0
        self.partial: list[bytes] = []   # a message that arrives in pieces
        self.partial_type = None
        self.stamp = None             # the receive time of the frames of one read

    def name(self) -> str:
        return self._name

    def on_ws_connected(self, transport) -> None:
        self.transport = transport
        peer = transport.underlying_transport.get_extra_info("peername")
        if peer:
            self._name = f"{peer[0]}:{peer[1]}"

    def on_ws_disconnected(self, transport) -> None:
        self.hub.remove(self)

    def on_ws_frame(self, transport, frame) -> None:
        try:
            self._frame(frame)
        except ProtocolError as exc:
            log.warning("client %s gone: %s", self.name(), exc)
            transport.disconnect()
        finally:
            if frame.last_in_buffer:      # the next read gets a new receive time
                self.stamp = None

    def _frame(self, frame) -> None:
        kind = frame.msg_type
        if kind == WSMsgType.BINARY and frame.fin:            # the common case, inline
            if self.state == "active" and _DATA_AT <= frame.payload_size <= MAX_CAN_MESSAGE_BYTES:
                body = frame.get_payload_as_bytes()
                if body[0] == BINARY_MESSAGE_TYPE:
                    self.stamp = self.stamp or _STAMP.pack(BINARY_MESSAGE_TYPE, time.time())
                    self.hub.relay(self, body, self.stamp)
            # else: not a frame of can_remote's binary protocol, or before the bus request
        elif kind in (WSMsgType.TEXT, WSMsgType.BINARY, WSMsgType.CONTINUATION):
            message = self._whole(kind, frame)
            if message is not None and message[0] == WSMsgType.TEXT:
                self._event(message[1])
        elif kind == WSMsgType.CLOSE:
            self.transport.send_close(frame.get_close_code())
            self.transport.disconnect()
        # PING is answered by picows (auto pong); PONG needs nothing

    def _whole(self, kind, frame):
        """(type, payload) of a message once its last frame is in, else None."""
        if kind != WSMsgType.CONTINUATION:
            self.partial, self.partial_type = [], kind
        elif self.partial_type is None:
            raise ProtocolError("a continuation frame without a message")
        self.partial.append(frame.get_payload_as_bytes())
        if sum(map(len, self.partial)) > MAX_FRAME_BYTES:
            raise ProtocolError(f"a WebSocket message of more than {MAX_FRAME_BYTES} bytes")
        if not frame.fin:
            return None
        kind, self.partial_type = self.partial_type, None
        pieces, self.partial = self.partial, []
        return kind, b"".join(pieces)

    def send(self, kind, payload: bytes) -> None:
        self.transport.send(kind, payload)

    def _event(self, payload: bytes) -> None:
        try:
            event = json.loads(payload)
            kind = event["type"]
        except (ValueError, KeyError, TypeError):
            raise ProtocolError("not a python-can-remote event") from None
        if self.state == "bus_request":
            if kind != "bus_request":
                raise ProtocolError("the client sent no bus request")
            config = event.get("payload", {}).get("config", {}) or {}
            try:
                self.filters = Filters(config.get("can_filters"))
            except (KeyError, TypeError, ValueError):
                raise ProtocolError(f"bad can_filters {config.get('can_filters')!r}") from None
            self.receive_own = bool(config.get("receive_own_messages", False))
            reply = {"type": "bus_response", "payload": {"channel_info": "Virtual bus channel hub"}}
            self.send(WSMsgType.TEXT, json.dumps(reply).encode())
            self.state = "active"
            self.hub.add(self)
        elif kind == "message":
            try:
                self.hub.relay(self, binary_from_json(event["payload"]),
                               _STAMP.pack(BINARY_MESSAGE_TYPE, time.time()))
            except (KeyError, TypeError, ValueError, struct.error):
                raise ProtocolError("a message event without a valid frame") from None
        else:   # periodic_start / periodic_stop: python-can-remote's server-side cyclic sends
            error = {"type": "error", "payload": f"the hub does not support {kind!r}"}
            self.send(WSMsgType.TEXT, json.dumps(error).encode())


class Hub:
    """The relay: ``serve_forever`` until ``stop``; ``port`` is the bound port."""

    def __init__(self, host: str = HUB_HOST, port: int = 0):
        self.host, self.port = host, port
        self.active: list[Client] = []
        self.frames = 0
        self._routes: dict[tuple, list[Client]] = {}
        self._loop = asyncio.new_event_loop()
        self._stopped = asyncio.Event()
        self._server = self._loop.run_until_complete(ws_create_server(
            self._client_for, host, port, max_frame_size=MAX_FRAME_BYTES))
        self.port = self._server.sockets[0].getsockname()[1]

    def _client_for(self, request) -> WSUpgradeResponseWithListener:
        """Binary when the client offers it, else JSON (python-can-remote's choice;
        a client that offers nothing is served in JSON, as its server does)."""
        offered = [p.strip() for p in
                   (request.headers.get("sec-websocket-protocol") or PROTOCOL_JSON).split(",")]
        protocol = PROTOCOL_BINARY if PROTOCOL_BINARY in offered else PROTOCOL_JSON
        response = WSUpgradeResponse.create_101_response(
            extra_headers={"Sec-WebSocket-Protocol": protocol})
        return WSUpgradeResponseWithListener(response, Client(self, protocol, "client"))

    def stop(self) -> None:
        """From any thread or a signal handler."""
        try:
            self._loop.call_soon_threadsafe(self._stopped.set)
        except RuntimeError:      # the loop is already closed
            pass

    def serve_forever(self) -> None:
        try:
            self._loop.run_until_complete(self._stopped.wait())
        finally:
            self.close()

    def close(self) -> None:
        for client in list(self.active):
            client.transport.disconnect()
        self._server.close()
        self._loop.run_until_complete(self._server.wait_closed())
        self._loop.close()

    def add(self, client: Client) -> None:
        self.active.append(client)
        self._routes.clear()

    def remove(self, client: Client) -> None:
        if client.dropped:
            log.warning("client %s: %d frame(s) dropped, it did not read them", client.name(),
                        client.dropped)
        if client in self.active:
            self.active.remove(client)
            self._routes.clear()

    def _receivers(self, sender: Client, arb_id: int, extended: bool) -> list[Client]:
        """The clients a frame of ``sender`` with this ID goes to (cached per
        sender and ID until a client comes or goes)."""
        key = (sender, arb_id, extended)
        found = self._routes.get(key)
        if found is None:
            if len(self._routes) >= MAX_ROUTES:    # e.g. a flood of random extended IDs
                self._routes.clear()
            found = self._routes[key] = [
                c for c in self.active if (c is not sender or c.receive_own)
                and c.filters.match(arb_id, extended)]
        return found

    def relay(self, sender: Client, body: bytes, stamp: bytes) -> None:
        self.frames += 1
        receivers = self._receivers(sender, int.from_bytes(body[_ID_AT:_ID_AT + 4], "big"),
                                    bool(body[_FLAGS_AT] & IS_EXTENDED_ID))
        if not receivers:
            return
        body = stamp + body[_ID_AT:]
        text = None
        for client in receivers:
            if client.transport.underlying_transport.get_write_buffer_size() > OUT_LIMIT_BYTES:
                if not client.dropped:
                    log.warning("client %s reads too slowly: frames for it are dropped "
                                "(counted)", client.name())
                client.dropped += 1
                continue
            if client.protocol == PROTOCOL_BINARY:
                client.send(WSMsgType.BINARY, body)
            else:
                text = text or json_from_binary(body).encode()
                client.send(WSMsgType.TEXT, text)


def _exit_with_parent(parent: int, hub: Hub) -> None:
    """A hub left behind by a killed launcher would serve an empty bus forever."""
    while os.getppid() == parent:
        time.sleep(0.5)
    hub.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ppaftc.hil.hub", description=__doc__.split("\n\n")[0])
    parser.add_argument("--port", type=int, default=HUB_DEFAULT_PORT,
                        help=f"TCP port on {HUB_HOST} (default {HUB_DEFAULT_PORT}; 0: a free "
                             "one); the bound port is printed on stdout once it listens")
    parser.add_argument("--rt-priority", type=int, metavar="N",
                        help="run at SCHED_FIFO priority N (root or CAP_SYS_NICE)")
    parser.add_argument("--parent", type=int, metavar="PID",
                        help="end when process PID (the launcher) is gone")
    args = parser.parse_args(argv)
    if args.rt_priority:
        from ppaftc.discrete.errors import ParameterError
        from .nodes import set_realtime_priority
        try:
            set_realtime_priority(args.rt_priority)
        except ParameterError as exc:
            parser.exit(2, f"{parser.prog}: error: {exc}\n")
    logging.basicConfig(level=logging.WARNING)
    try:
        hub = Hub(HUB_HOST, args.port)
    except OSError as exc:
        parser.exit(2, f"{parser.prog}: error: cannot listen on {HUB_HOST}:{args.port}: "
                       f"{exc.strerror}\n")
    print(hub.port, flush=True)      # the launcher waits for this line
    signal.signal(signal.SIGTERM, lambda *_: hub.stop())
    if args.parent:
        threading.Thread(target=_exit_with_parent, args=(args.parent, hub), daemon=True).start()
    try:
        hub.serve_forever()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
