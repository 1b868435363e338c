"""Bus selection: flags, then python-can's configuration, then vcan0 or the hub."""
import can
import pytest

from ppaftc.hil import bus as B
from ppaftc.hil.faults import BusFaults, FaultyBus, corrupt_frame
from ppaftc.discrete.errors import ParameterError


@pytest.fixture
def clean_config(monkeypatch, tmp_path):
    """No CAN_* variables and no config files of the machine."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr("can.util.CONFIG_FILES", [str(tmp_path / "none.conf")])
    monkeypatch.setattr("can.rc", {})


def test_flags_win(clean_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can0")
    spec = B.resolve_bus("virtual", "mine")
    assert (spec.interface, spec.channel, spec.default_hub) == ("virtual", "mine", False)


def test_environment_is_used(clean_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    monkeypatch.setenv("CAN_CHANNEL", "239.74.163.2")
    spec = B.resolve_bus()
    assert (spec.interface, spec.channel) == ("udp_multicast", "239.74.163.2")


def test_config_file_is_used(clean_config, monkeypatch, tmp_path):
    conf = tmp_path / "can.conf"
    conf.write_text("[default]\ninterface = virtual\nchannel = from-file\n")
    monkeypatch.setattr("can.util.CONFIG_FILES", [str(conf)])
    assert B.resolve_bus().channel == "from-file"


@pytest.mark.parametrize("has_vcan, expected", [(True, ("socketcan", "vcan0", False)),
                                                (False, ("remote", "ws://127.0.0.1:54701/", True))])
def test_default(clean_config, monkeypatch, has_vcan, expected):
    monkeypatch.setattr(B, "vcan_exists", lambda name="vcan0": has_vcan)
    spec = B.resolve_bus()
    assert (spec.interface, spec.channel, spec.default_hub) == expected


def test_bad_configurations(clean_config):
    with pytest.raises(ParameterError, match="without an interface"):
        B.resolve_bus(None, "vcan0")
    with pytest.raises(ParameterError, match="needs a channel"):
        B.resolve_bus("socketcan", None)


def test_fault_probabilities_are_checked():
    with pytest.raises(ParameterError):
        BusFaults(drop=1.5)


class Sink(can.BusABC):
    def __init__(self):
        self.sent = []
        super().__init__(channel="sink")

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        return None, False


def test_fault_wrapper_drops_duplicates_and_corrupts_at_the_given_rates():
    import random
    sink = Sink()
    bus = FaultyBus(sink, BusFaults(drop=0.2, duplicate=0.1, corrupt=0.1, seed=1))
    msg = can.Message(arbitration_id=0x22, is_extended_id=False, data=bytes(8))
    for _ in range(5000):
        bus.send(msg)
    c = bus.counts
    assert 900 < c["dropped"] < 1100
    assert len(sink.sent) == 5000 - c["dropped"] + c["duplicated"]
    assert 300 < c["corrupted"] < 500
    bad = corrupt_frame(msg, random.Random(0))
    assert sum(a != b for a, b in zip(bad.data, msg.data)) == 1
    bus.shutdown()
