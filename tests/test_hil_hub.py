"""The loopback hub (hil/hub.py): a relay in python-can-remote's protocol that
python-can's ``remote`` clients use unchanged."""
from __future__ import annotations

import socket
import time

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from benchmarks.security import raw_frames
from ppaftc.hil.bus import hub_channel, start_hub, stop_process
from ppaftc.hil.hub import Filters
from tools import needs

pytestmark = needs("hub")


@pytest.fixture
def hub():
    proc, port = start_hub()
    buses = []

    def connect(**options):
        bus = can.Bus(interface="remote", channel=hub_channel(port), **options)
        buses.append(bus)
        return bus
    connect.port = port
    yield connect
    for bus in buses:
        bus.shutdown()
    stop_process(proc)
    assert proc.returncode == 0


def _drain(bus, timeout=0.3):
    out = []
    while (msg := bus.recv(timeout)) is not None:
        out.append(msg)
    return out


def test_every_other_client_gets_every_frame_in_order_stamped_by_the_hub(hub):
    a, b, c = hub(fd=True), hub(fd=True), hub(fd=True)
    before = time.time()
    sent = [can.Message(arbitration_id=0x22, is_extended_id=False, is_fd=True,
                        data=bytes(range(16))),
            can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=b"\x01\x02"),
            can.Message(arbitration_id=0x43, is_extended_id=False, is_remote_frame=True, dlc=8)]
    for msg in sent:
        a.send(msg)
    for receiver in (b, c):
        got = _drain(receiver)
        assert [(m.arbitration_id, m.is_extended_id, m.is_fd, m.is_remote_frame, m.dlc,
                 bytes(m.data)) for m in got] == \
               [(m.arbitration_id, m.is_extended_id, m.is_fd, m.is_remote_frame, m.dlc,
                 bytes(m.data)) for m in sent]
        stamps = [m.timestamp for m in got]
        assert stamps == sorted(stamps) and before <= stamps[0] <= time.time()
    assert _drain(a, 0.1) == []           # a sender does not hear itself


def test_acceptance_filters_are_applied_in_the_hub(hub):
    sender = hub()
    node = hub(can_filters=[{"can_id": 0x43, "can_mask": 0x7FF, "extended": False},
                            {"can_id": 0x100, "can_mask": 0x700}])
    for frame_id in (0x000, 0x043, 0x044, 0x143, 0x155, 0x200):
        sender.send(can.Message(arbitration_id=frame_id, is_extended_id=False, data=bytes(8)))
    assert [m.arbitration_id for m in _drain(node)] == [0x043, 0x143, 0x155]


def test_a_batch_written_straight_to_the_socket_arrives_whole_and_in_order(hub):
    """What the flood benchmark's raw client does: 20,000 frames in one write."""
    reader = hub()
    writer = hub()
    ids = [i % 0x20 for i in range(20_000)]
    writer.socket.sendall(raw_frames(ids))
    got = [m.arbitration_id for m in _drain(reader, 1.0)]
    assert got == ids


def test_a_client_that_is_not_a_websocket_is_turned_away_and_the_hub_stays_up(hub):
    with socket.create_connection(("127.0.0.1", hub.port), timeout=5) as s:
        s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")
        assert s.recv(100).startswith(b"HTTP/1.1 400 Bad Request")
    with socket.create_connection(("127.0.0.1", hub.port), timeout=5) as s:
        s.sendall(b"\x00" * 100 + b"\r\n\r\n")       # garbage
        assert s.recv(100).startswith(b"HTTP/1.1 400 Bad Request")
    a, b = hub(), hub()
    a.send(can.Message(arbitration_id=0x7, is_extended_id=False, data=b"x"))
    assert [m.arbitration_id for m in _drain(b)] == [0x7]


FILTER = st.fixed_dictionaries(
    {"can_id": st.integers(0, 0x1FFFFFFF), "can_mask": st.sampled_from(
        [0x7FF, 0x1FFFFFFF, 0x700, 0x0, 0x7F0]) | st.integers(0, 0x1FFFFFFF)},
    optional={"extended": st.booleans()})


@given(filters=st.lists(FILTER, max_size=4), arb_id=st.integers(0, 0x1FFFFFFF),
       extended=st.booleans())
def test_the_hubs_filters_match_exactly_what_python_cans_would(filters, arb_id, extended):
    if not extended:
        arb_id &= 0x7FF
    msg = can.Message(arbitration_id=arb_id, is_extended_id=extended)
    bus = can.Bus(interface="virtual", channel="filters-oracle", can_filters=filters or None)
    try:
        assert Filters(filters).match(arb_id, extended) == bus._matches_filters(msg)
    finally:
        bus.shutdown()


def test_a_json_only_client_is_served_in_json(hub):
    """python-can-remote's text protocol (can.json.v1), as its web page speaks it."""
    import json

    from can_remote.websocket import WebSocket
    ws = WebSocket(hub_channel(hub.port), ["can.json.v1"])
    assert ws.protocol == "can.json.v1"
    ws.send(json.dumps({"type": "bus_request", "payload": {"config": {}}}))
    assert json.loads(ws.read())["type"] == "bus_response"
    binary = hub()
    ws.send(json.dumps({"type": "message", "payload": {
        "arbitration_id": 0x123, "is_extended_id": False, "dlc": 2, "data": [1, 2]}}))
    got = binary.recv(2.0)
    assert (got.arbitration_id, bytes(got.data)) == (0x123, b"\x01\x02")
    binary.send(can.Message(arbitration_id=0x321, is_extended_id=False, is_fd=True,
                            data=bytes(range(12))))
    event = json.loads(ws.read())
    assert event["type"] == "message"
    assert (event["payload"]["arbitration_id"], event["payload"]["data"],
            event["payload"]["is_fd"]) == (0x321, list(range(12)), True)
    ws.close()
