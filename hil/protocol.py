"""The CAN protocol between the emulator and the controller, driven by ``ppaftc.dbc``.

The DBC file is the source of truth: every payload is encoded and decoded by
cantools from it.  This module adds what a DBC cannot say: the ID scheme
(ODrive's ``node_id << 5 | cmd_id``), the E2E protection of the sensor and
command frames (``e2e.py``), the flag bits, the checks a receiver makes
before it trusts a frame, and the ``Link``: a node's encoder and decoder,
with the SecOC trailer (``secoc.py``) when it holds a key (docs/protocol.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import can
import cantools

from ppaftc.discrete.errors import InputFileError, ParameterError
from ppaftc.discrete.simulate import Quantiser, quantise
from ppaftc.discrete.validation import read_regular_file

from .e2e import CounterState, CounterStatus, check_counter, e2e_crc
from .secoc import PDU_BYTES, Authenticator, is_secured

NODE_EMULATOR, NODE_CONTROLLER = 1, 2
CMD_STATUS, CMD_SENSOR, CMD_COMMAND = 1, 2, 3
CMD_TELEM_ERROR, CMD_TELEM_THETA, CMD_TELEM_GAIN = 4, 5, 6
CMD_CONFIG = 7


def frame_id(node_id: int, cmd_id: int) -> int:
    """ODrive CAN Simple convention: 6-bit node ID above a 5-bit command ID."""
    return node_id << 5 | cmd_id


EMU_STATUS_ID = frame_id(NODE_EMULATOR, CMD_STATUS)
SENSOR_ID = frame_id(NODE_EMULATOR, CMD_SENSOR)
EMU_CONFIG_ID = frame_id(NODE_EMULATOR, CMD_CONFIG)
CTRL_STATUS_ID = frame_id(NODE_CONTROLLER, CMD_STATUS)
CTRL_CONFIG_ID = frame_id(NODE_CONTROLLER, CMD_CONFIG)
COMMAND_ID = frame_id(NODE_CONTROLLER, CMD_COMMAND)
TELEM_IDS = tuple(frame_id(NODE_CONTROLLER, c) for c in (CMD_TELEM_ERROR, CMD_TELEM_THETA,
                                                         CMD_TELEM_GAIN))
E2E_IDS = (SENSOR_ID, COMMAND_ID)
# What each node reads (its acceptance filters): the other node's frames.
EMULATOR_READS = frozenset({COMMAND_ID, CTRL_STATUS_ID, CTRL_CONFIG_ID})
CONTROLLER_READS = frozenset({SENSOR_ID, EMU_STATUS_ID, EMU_CONFIG_ID})
SEQ_MODULO = 1 << 16

# Sensor_Flags
SENSOR_SAFE_STATE, SENSOR_LAST_SAMPLE, SENSOR_STOPPED = 1, 2, 4
# Sensor_Kind: the frame carries the angle (Q7.24 rad) or the encoder's count
SENSOR_ANGLE, SENSOR_COUNT = 0, 1
# Command_Flags
COMMAND_SATURATED, COMMAND_SENSOR_LOST, COMMAND_RESTARTED, COMMAND_INVALID = 1, 2, 4, 8
# EmuStatus_State / CtrlStatus_State
EMU_RUNNING, EMU_SAFE_STATE, EMU_DONE, EMU_STOPPED = 1, 2, 3, 4
CTRL_WAITING, CTRL_RUNNING, CTRL_STALE = 1, 2, 3

# A sensor frame may move the controller's step forward by at most this much
# plant time past its last step or the emulator's (authenticated) heartbeat;
# farther is refused ("sequence"), so no single frame can throw the step off.
MAX_SEQ_JUMP_S = 0.25

# Why a receiver refused a frame (the keys of the rejected-frame counters).
REJECT_REASONS = ("kind", "foreign_id", "dlc", "mac", "freshness", "crc", "counter", "range",
                  "sequence")


@dataclass(frozen=True)
class Protocol:
    """The loaded DBC and what is derived from it; immutable, pass it explicitly."""

    db: Any
    position: Quantiser          # Sensor_Position
    voltage: Quantiser           # Command_Voltage
    path: str
    known_ids: frozenset = frozenset()

    def message(self, name: str):
        return self.db.get_message_by_name(name)


def default_dbc_path() -> Path:
    return Path(str(resources.files("ppaftc.hil") / "ppaftc.dbc"))


def signal_quantiser(signal) -> Quantiser:
    """The scaled-integer grid of a DBC signal, limited to its [min|max] and its bits."""
    lo_bits = -(1 << (signal.length - 1)) if signal.is_signed else 0
    hi_bits = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
    raw_min = max(lo_bits, math.ceil((signal.minimum - signal.offset) / signal.scale - 1e-9))
    raw_max = min(hi_bits, math.floor((signal.maximum - signal.offset) / signal.scale + 1e-9))
    return Quantiser(resolution=signal.scale, raw_min=raw_min, raw_max=raw_max)


MAX_DBC_BYTES = 1 << 20


def load_protocol(path: str | Path | None = None) -> Protocol:
    """The protocol of a DBC file; one that is missing, not a regular file, not
    a DBC or without the project's messages is an ``InputFileError``."""
    path = Path(path) if path is not None else default_dbc_path()
    read_regular_file(path, "DBC file", MAX_DBC_BYTES)     # not a FIFO, a device or huge
    try:
        db = cantools.database.load_file(str(path), database_format="dbc")
        sensor, command = db.get_message_by_name("Sensor"), db.get_message_by_name("Command")
        position = sensor.get_signal_by_name("Sensor_Position")
        voltage = command.get_signal_by_name("Command_Voltage")
    except (cantools.database.Error, UnicodeDecodeError) as exc:
        raise InputFileError(f"DBC file {path} is not a valid DBC: {exc}") from None
    except KeyError as exc:
        raise InputFileError(f"DBC file {path} has no message or signal {exc}") from None
    return Protocol(db=db, position=signal_quantiser(position),
                    voltage=signal_quantiser(voltage), path=str(path),
                    known_ids=frozenset(m.frame_id for m in db.messages))


def _fit(signal, value: float) -> float:
    """A value made encodable: NaN -> 0, saturated to the signal's range, on its grid."""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float) and math.isnan(value):
        value = 0.0
    value = min(max(value, signal.minimum), signal.maximum)
    if signal.scale == 1 and signal.offset == 0:
        return int(value)
    return quantise(signal_quantiser(signal), value)


def encode(proto: Protocol, name: str, values: dict[str, float]) -> can.Message:
    """A frame from signal values in real units (saturated to each signal's range);
    the CRC of an E2E frame is computed here and need not be given."""
    message = proto.message(name)
    data = {signal.name: _fit(signal, values.get(signal.name, 0)) for signal in message.signals}
    # a multiplexed message (Sensor) encodes only the signals its selector picks
    payload = bytearray(message.encode(message.gather_signals(data)))
    if message.frame_id in E2E_IDS:
        payload[0] = e2e_crc(message.frame_id, payload[1:])
    return can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=payload)


@dataclass(frozen=True)
class Frame:
    """A frame that passed every stateless check: known ID, DLC, CRC, ranges."""

    name: str
    frame_id: int
    signals: dict[str, float]
    timestamp: float


def decode(proto: Protocol, msg: can.Message) -> Frame | str:
    """The decoded frame, or the reason (one of REJECT_REASONS) it is refused.

    The alive counter's sequence is checked by the receiver (``e2e.check_counter``);
    here only its range."""
    if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
        return "kind"
    return decode_payload(proto, msg.arbitration_id, bytes(msg.data), msg.timestamp)


def decode_payload(proto: Protocol, frame_id: int, data: bytes, timestamp: float) -> Frame | str:
    """The DBC checks of a payload: known ID, length, E2E CRC, ranges."""
    try:
        message = proto.db.get_message_by_frame_id(frame_id)
    except KeyError:
        return "foreign_id"
    if len(data) != message.length:
        return "dlc"
    if message.frame_id in E2E_IDS and data[0] != e2e_crc(message.frame_id, data[1:]):
        return "crc"
    signals = message.decode(data, decode_choices=False, scaling=True)
    for name, value in signals.items():     # (those its multiplexer selects)
        signal = message.get_signal_by_name(name)
        if not signal.minimum <= value <= signal.maximum:
            return "counter" if name.endswith("_Counter") else "range"
    return Frame(message.name, message.frame_id, signals, timestamp)


class Link:
    """One node's view of the bus: frames out (DBC, E2E CRC, quantised once
    here) and in (every check), authenticated when it holds a key.

    With an ``Authenticator`` every frame goes out as a 16-byte CAN FD frame
    with the SecOC trailer and only such frames, authentic and fresh, come in;
    without one, classic 8-byte frames with E2E protection only."""

    def __init__(self, proto: Protocol, auth: Authenticator | None = None):
        self.proto, self.auth = proto, auth

    @property
    def authenticated(self) -> bool:
        return self.auth is not None

    def encode(self, name: str, values: dict[str, float]) -> can.Message:
        msg = encode(self.proto, name, values)
        if self.auth is None:
            return msg
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, is_fd=True,
                           data=self.auth.sign(msg.arbitration_id, bytes(msg.data)))

    def decode(self, msg: can.Message) -> Frame | str:
        if self.auth is None:
            return decode(self.proto, msg)
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return "kind"
        if msg.arbitration_id not in self.proto.known_ids:
            return "foreign_id"        # before the MAC: a flood costs a set lookup
        pdu = self.auth.verify(msg)
        if isinstance(pdu, str):
            return pdu
        return decode_payload(self.proto, msg.arbitration_id, pdu, msg.timestamp)


def decode_logged(proto: Protocol, msg: can.Message) -> Frame | str:
    """A frame of a log: the payload of an authenticated frame is decoded without
    its MAC being checked (the session key is gone with the run)."""
    data = bytes(msg.data)
    if is_secured(msg, data):
        return decode_payload(proto, msg.arbitration_id, data[:PDU_BYTES], msg.timestamp)
    return decode(proto, msg)


def sensor_signals(y: float, count_rad: float) -> dict[str, float]:
    """The Sensor frame's reading of y: the angle (rounded to Q7.24 by the link),
    or, with an encoder (``count_rad`` > 0, one count in rad), the counter's
    whole count, which crosses the bus exactly.  y is then a whole number of
    counts times ``count_rad`` (``drive.measured_angle``); a non-finite y is
    saturated as any value is."""
    if count_rad <= 0.0:
        return {"Sensor_Kind": SENSOR_ANGLE, "Sensor_Position": y}
    count = y / count_rad
    return {"Sensor_Kind": SENSOR_COUNT,
            "Sensor_Count": round(count) if math.isfinite(count) else count}


def sensor_reading(frame: Frame, count_rad: float) -> float | None:
    """y of a Sensor frame for a receiver whose sensor has counts of ``count_rad``
    rad (0: an angle sensor); None if the frame carries the other kind."""
    if int(frame.signals["Sensor_Kind"]) == SENSOR_COUNT:
        return frame.signals["Sensor_Count"] * count_rad if count_rad > 0.0 else None
    return frame.signals["Sensor_Position"] if count_rad <= 0.0 else None


def sensor_quantiser(proto: Protocol, count_rad: float) -> Quantiser | None:
    """What the bus does to y (``simulate``'s ``sensor_quantiser`` for the same
    run): Q7.24 for an angle, nothing for a count (it is sent exactly)."""
    return proto.position if count_rad <= 0.0 else None


def as_link(link: "Link | Protocol") -> Link:
    """A bare Protocol is an unauthenticated link (the in-process tests use it)."""
    return link if isinstance(link, Link) else Link(link)


class ConfigMismatch(ParameterError):
    """The other node runs another configuration: neither may run with it."""

    def __init__(self, ours: int, theirs: int, other: str):
        super().__init__(f"the {other}'s configuration hash {theirs:016x} differs from ours "
                         f"{ours:016x}: both nodes need the same scenario, run, --fs, "
                         f"--watchdog, DBC and authentication")
        self.ours, self.theirs = ours, theirs


def config_signals(name: str, config_hash: int) -> dict[str, int]:
    """The signals of an EmuConfig / CtrlConfig frame carrying ``config_hash``."""
    return {f"{name}_HashLo": config_hash & 0xFFFFFFFF, f"{name}_HashHi": config_hash >> 32}


def config_hash_of(frame: Frame) -> int:
    return int(frame.signals[f"{frame.name}_HashLo"]) | int(frame.signals[f"{frame.name}_HashHi"]) << 32


def unwrap_seq(seq: int, near: int) -> int:
    """The step number k with k = seq (mod 2^16) closest to ``near``."""
    k = near + ((seq - near + SEQ_MODULO // 2) % SEQ_MODULO) - SEQ_MODULO // 2
    return max(k, 0)


@dataclass(frozen=True)
class Received:
    """What a receiver makes of one frame of the E2E stream it listens to."""

    frame: Frame | str           # the frame, or why it was refused
    state: CounterState          # the receiver's counter state after it
    lost: int = 0                # frames missing before it (alive-counter gap)
    resync: bool = False         # the counter jumped: refused, the next one counts


def receive(link: Link | Protocol, state: CounterState, msg: can.Message,
            e2e_id: int) -> Received:
    """The link's checks, then the alive counter of the ``e2e_id`` stream.

    Frames of other IDs are decoded but leave the counter state alone (a node
    on udp_multicast also hears its own frames)."""
    frame = as_link(link).decode(msg)
    if isinstance(frame, str) or frame.frame_id != e2e_id:
        return Received(frame, state)
    counter_name = f"{frame.name}_Counter"
    check = check_counter(state, int(frame.signals[counter_name]))
    if not check.accepted:
        return Received("counter", check.state,
                        resync=check.status is CounterStatus.WRONG_SEQUENCE)
    return Received(frame, check.state, lost=check.lost)
