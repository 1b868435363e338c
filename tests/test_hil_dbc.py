"""The DBC declares only ranges its raw signals can hold, and what a node can
send (the encoder saturates to the declared range) is never refused."""
import math

import pytest

from ppaftc.hil import protocol as P

PROTO = P.load_protocol()
SIGNALS = [(m.name, s) for m in PROTO.db.messages for s in m.signals]


def raw_limits(signal):
    lo = -(1 << (signal.length - 1)) if signal.is_signed else 0
    hi = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
    return lo * signal.scale + signal.offset, hi * signal.scale + signal.offset


@pytest.mark.parametrize("message, signal", SIGNALS, ids=[s.name for _, s in SIGNALS])
def test_declared_range_is_representable(message, signal):
    lo, hi = raw_limits(signal)
    assert lo <= signal.minimum <= signal.maximum <= hi


@pytest.mark.parametrize("message, signal", SIGNALS, ids=[s.name for _, s in SIGNALS])
@pytest.mark.parametrize("value", [-math.inf, -1e12, 0.0, 1e12, math.inf])
def test_any_value_a_node_sends_is_accepted(message, signal, value):
    if signal.name.endswith("_CRC"):
        return                      # computed by the encoder
    values = {signal.name: value}
    if signal.multiplexer_ids:          # (Sensor_Count) sent with its selector
        values[signal.multiplexer_signal] = signal.multiplexer_ids[0]
    msg = P.encode(PROTO, message, values)
    frame = P.decode(PROTO, msg)
    assert isinstance(frame, P.Frame), frame
    assert signal.minimum <= frame.signals[signal.name] <= signal.maximum


def test_command_voltage_is_the_whole_q19_12_word():
    assert PROTO.voltage.raw_min == -2**31 and PROTO.voltage.raw_max == 2**31 - 1
