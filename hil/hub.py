"""The loopback CAN hub: ``python -m hil.hub --port PORT``.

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
relay is one thread over ``selectors``: the WebSocket protocol (handshake,
masking, framing, ping and close) is that of websockets' sans-I/O core
(``ServerProtocol``), so the hub keeps its own loop and buffers (wsproto, the
other sans-I/O layer, parses a frame in 28 us against 8 us here, and a flood of
20,000 frames/s took most of a core, docs/benchmarks.md); a frame's ID is read and its bytes go
to the send buffer of each client whose filters accept it.  A client that
does not read (its buffer past ``OUT_LIMIT_BYTES``) loses frames, as a CAN
controller whose receive FIFO overruns; the hub counts them and says so once
per client.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import selectors
import signal
import socket
import struct
import sys
import threading
import time

from websockets.frames import Frame, Opcode
from websockets.http11 import Request
from websockets.server import ServerProtocol

from .bus import HUB_DEFAULT_PORT, HUB_HOST

log = logging.getLogger("hil.hub")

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
RECV_BYTES = 1 << 16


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


def _select_protocol(_connection: ServerProtocol, offered) -> str:
    """Binary when the client offers it, else JSON (python-can-remote's own choice;
    a client that offers nothing is served in JSON, as its server does)."""
    return PROTOCOL_BINARY if PROTOCOL_BINARY in offered else PROTOCOL_JSON


class Client:
    def __init__(self, sock: socket.socket, address):
        self.sock, self.address = sock, address
        self.ws = ServerProtocol(subprotocols=[PROTOCOL_BINARY, PROTOCOL_JSON],
                                 select_subprotocol=_select_protocol, max_size=MAX_FRAME_BYTES)
        self.outbuf = bytearray()
        self.state = "http"           # http -> bus_request -> active
        self.protocol = PROTOCOL_BINARY
        self.filters = Filters(None)
        self.receive_own = False
        self.dropped = 0
        self.partial: list[Frame] = []   # a message that arrives in pieces
        self.closing = False          # the WebSocket has ended: close once its bytes are out
        self.want_write = False       # registered for EVENT_WRITE (a send buffer left over)

    def name(self) -> str:
        return f"{self.address[0]}:{self.address[1]}"

    def take_output(self) -> None:
        """Move what the protocol wants sent into the send buffer (b"": close after it)."""
        for data in self.ws.data_to_send():
            if data:
                self.outbuf += data
            else:
                self.closing = True


class Hub:
    """The relay: ``serve_forever`` until ``stop``; ``port`` is the bound port."""

    def __init__(self, host: str = HUB_HOST, port: int = 0):
        self.listener = socket.create_server((host, port), reuse_port=False)
        self.listener.setblocking(False)
        self.port = self.listener.getsockname()[1]
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.listener, selectors.EVENT_READ, None)
        self.clients: list[Client] = []
        self.active: list[Client] = []
        self.frames = 0
        self._dirty: dict[Client, None] = {}    # clients with new bytes to send, in order
        self._routes: dict[tuple, list[Client]] = {}
        self._stop_r, self._stop_w = os.pipe()
        os.set_blocking(self._stop_w, False)
        self.sel.register(self._stop_r, selectors.EVENT_READ, "stop")

    def stop(self) -> None:
        try:
            os.write(self._stop_w, b"x")
        except OSError:
            pass

    def serve_forever(self) -> None:
        try:
            while True:
                for key, events in self.sel.select():
                    if key.data is None:
                        self._accept()
                    elif key.data == "stop":
                        return
                    else:
                        client = key.data
                        if events & selectors.EVENT_READ:
                            self._read(client)
                        if events & selectors.EVENT_WRITE and client.sock.fileno() >= 0:
                            self._flush(client)
        finally:
            self.close()

    def close(self) -> None:
        for client in list(self.clients):
            self._drop(client, None)
        self.sel.close()
        self.listener.close()
        for fd in (self._stop_r, self._stop_w):
            try:
                os.close(fd)
            except OSError:
                pass

    # --- connections --------------------------------------------------------

    def _accept(self) -> None:
        try:
            sock, address = self.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = Client(sock, address)
        self.clients.append(client)
        self.sel.register(sock, selectors.EVENT_READ, client)

    def _drop(self, client: Client, reason: str | None) -> None:
        if client not in self.clients:
            return
        if reason:
            log.warning("client %s gone: %s", client.name(), reason)
        if client.dropped:
            log.warning("client %s: %d frame(s) dropped, it did not read them", client.name(),
                        client.dropped)
        self.clients.remove(client)
        if client in self.active:
            self.active.remove(client)
        self._routes.clear()
        try:
            self.sel.unregister(client.sock)
        except (KeyError, ValueError):
            pass
        client.sock.close()

    def _read(self, client: Client) -> None:
        try:
            data = client.sock.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(client, exc.strerror)
            return
        if not data:
            self._drop(client, None if client.closing else "connection closed")
            return
        client.ws.receive_data(data)
        try:
            self._events(client)
        except ProtocolError as exc:
            self._drop(client, str(exc))
        # one send per receiver for everything this read relayed
        dirty, self._dirty = self._dirty, {}
        for receiver in dirty:
            if receiver in self.clients:
                self._flush(receiver)

    def _events(self, client: Client) -> None:
        """Every event of the client's input; the frames of one read share the hub's
        receive time."""
        stamp = None
        for event in client.ws.events_received():
            if isinstance(event, Request):
                self._accept_upgrade(client, event)
                continue
            message = self._whole(client, event)
            if message is None:
                continue        # a control frame (answered by the protocol), or not yet whole
            opcode, body = message
            if opcode is Opcode.TEXT:
                self._event(client, body)
            elif (client.state == "active" and _DATA_AT <= len(body) <= MAX_CAN_MESSAGE_BYTES
                    and body[0] == BINARY_MESSAGE_TYPE):
                stamp = stamp or _STAMP.pack(BINARY_MESSAGE_TYPE, time.time())
                self._relay(client, body, stamp)
            # else: not a frame of can_remote's binary protocol, or before the bus request
        self._dirty[client] = None      # the protocol's own answers (handshake, pong, close)

    @staticmethod
    def _whole(client: Client, frame: Frame) -> tuple[Opcode, bytes] | None:
        """(opcode, payload) of a data message once its last frame is in, else None.
        The protocol bounds a message's size (``max_size``)."""
        if frame.opcode not in (Opcode.TEXT, Opcode.BINARY, Opcode.CONT):
            return None
        if frame.fin and not client.partial:
            return frame.opcode, frame.data
        client.partial.append(frame)
        if not frame.fin:
            return None
        pieces, client.partial = client.partial, []
        return pieces[0].opcode, b"".join(p.data for p in pieces)

    def _accept_upgrade(self, client: Client, request: Request) -> None:
        response = client.ws.accept(request)     # an HTTP error for a request that is not one
        client.ws.send_response(response)
        if response.status_code == 101:
            client.protocol = client.ws.subprotocol or PROTOCOL_JSON
            client.state = "bus_request"

    def _send_text(self, client: Client, text: str) -> None:
        client.ws.send_text(text.encode())
        self._dirty[client] = None

    def _event(self, client: Client, payload: bytes) -> None:
        try:
            event = json.loads(payload)
            kind = event["type"]
        except (ValueError, KeyError, TypeError):
            raise ProtocolError("not a python-can-remote event") from None
        if client.state == "bus_request":
            if kind != "bus_request":
                raise ProtocolError("the client sent no bus request")
            config = event.get("payload", {}).get("config", {}) or {}
            try:
                client.filters = Filters(config.get("can_filters"))
            except (KeyError, TypeError, ValueError):
                raise ProtocolError(f"bad can_filters {config.get('can_filters')!r}") from None
            client.receive_own = bool(config.get("receive_own_messages", False))
            reply = {"type": "bus_response", "payload": {"channel_info": "Virtual bus channel hub"}}
            self._send_text(client, json.dumps(reply))
            client.state = "active"
            self.active.append(client)
            self._routes.clear()
        elif kind == "message" and client.state == "active":
            try:
                self._relay(client, binary_from_json(event["payload"]),
                            _STAMP.pack(BINARY_MESSAGE_TYPE, time.time()))
            except (KeyError, TypeError, ValueError, struct.error):
                raise ProtocolError("a message event without a valid frame") from None
        else:   # periodic_start / periodic_stop: python-can-remote's server-side cyclic sends
            error = {"type": "error", "payload": f"the hub does not support {kind!r}"}
            self._send_text(client, json.dumps(error))

    # --- the relay ------------------------------------------------------------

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

    def _relay(self, sender: Client, body: bytes, stamp: bytes) -> None:
        self.frames += 1
        receivers = self._receivers(sender, int.from_bytes(body[_ID_AT:_ID_AT + 4], "big"),
                                    bool(body[_FLAGS_AT] & IS_EXTENDED_ID))
        if not receivers:
            return
        body = stamp + body[_ID_AT:]
        text = None
        for client in receivers:
            if len(client.outbuf) > OUT_LIMIT_BYTES:
                if not client.dropped:
                    log.warning("client %s reads too slowly: frames for it are dropped "
                                "(counted)", client.name())
                client.dropped += 1
                continue
            if client.protocol == PROTOCOL_BINARY:
                client.ws.send_binary(body)
            else:
                text = text or json_from_binary(body).encode()
                client.ws.send_text(text)
            if not client.want_write:
                self._dirty[client] = None

    def _flush(self, client: Client) -> None:
        client.take_output()
        if client.outbuf:
            try:
                sent = client.sock.send(client.outbuf)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError as exc:
                self._drop(client, exc.strerror)
                return
            del client.outbuf[:sent]
        if client.closing and not client.outbuf:   # closed in order, or turned away
            self._drop(client, None if client.ws.handshake_exc is None
                       else f"not a WebSocket client: {client.ws.handshake_exc}")
            return
        want = bool(client.outbuf)
        if want != client.want_write:     # the kernel's buffer is full: wait until it drains
            client.want_write = want
            try:
                self.sel.modify(client.sock, selectors.EVENT_READ
                                | (selectors.EVENT_WRITE if want else 0), client)
            except (KeyError, ValueError):
                pass


class ProtocolError(Exception):
    """A client that does not speak python-can-remote's protocol."""


def _exit_with_parent(parent: int, hub: Hub) -> None:
    """A hub left behind by a killed launcher would serve an empty bus forever."""
    while os.getppid() == parent:
        time.sleep(0.5)
    hub.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hil.hub", description=__doc__.split("\n\n")[0])
    parser.add_argument("--port", type=int, default=HUB_DEFAULT_PORT,
                        help=f"TCP port on {HUB_HOST} (default {HUB_DEFAULT_PORT}; 0: a free "
                             "one); the bound port is printed on stdout once it listens")
    parser.add_argument("--rt-priority", type=int, metavar="N",
                        help="run at SCHED_FIFO priority N (root or CAP_SYS_NICE)")
    parser.add_argument("--parent", type=int, metavar="PID",
                        help="end when process PID (the launcher) is gone")
    args = parser.parse_args(argv)
    if args.rt_priority:
        from ppaftc_discrete.errors import ParameterError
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
