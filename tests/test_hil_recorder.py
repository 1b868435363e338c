"""The launcher's recorder: telemetry frames fill the trace's internals, the log
has a size cap, rejected and foreign frames are counted; the run configuration
file round-trips and its hash tells configurations apart."""
import dataclasses

import can
import numpy as np
import pytest

from ppaftc.hil import protocol as P
from ppaftc.hil.bus import BusSpec
from ppaftc.hil.launcher import _Recorder
from ppaftc.hil.runconfig import RunConfig, read_run_config, write_run_config
from ppaftc.hil.secoc import Authenticator, SessionKey

PROTO = P.load_protocol()
KEY = SessionKey.fresh()


class Writer:
    def __init__(self):
        self.frames = []

    def on_message_received(self, msg):
        self.frames.append(msg)


def telemetry_burst(link, k, z1):
    return [link.encode("TelemError", {"TelemError_Seq": k, "TelemError_Z1": z1}),
            link.encode("TelemTheta", {"TelemTheta_Theta1": 0.5, "TelemTheta_Theta2": -0.25,
                                       "TelemTheta_D1": 1.0, "TelemTheta_XiBias": 2.0}),
            link.encode("TelemGain", {"TelemGain_Xi": 3.0, "TelemGain_Z2": -4.0})]


def test_telemetry_frames_fill_the_trace_at_their_periods(tmp_path):
    node = P.Link(PROTO, Authenticator(KEY))
    log = tmp_path / "log.asc"
    log.write_text("")
    rec = _Recorder(Writer(), log, 1 << 30, P.Link(PROTO, Authenticator(KEY)), n=100)
    for k in (10, 20):
        rec.on_message_received(node.encode("Sensor", {"Sensor_Seq": k, "Sensor_Position": 0.1}))
        for msg in telemetry_burst(node, k, z1=k / 80):        # on the Q3.12 grid
            rec.on_message_received(msg)
    # a burst whose TelemError was lost is not attributed to the previous period
    rec.on_message_received(telemetry_burst(node, 30, 0.3)[1])
    tel = rec.telemetry
    assert tel["z1"][10] == 0.125 and tel["z1"][20] == 0.25
    assert tel["theta1_hat"][20] == 0.5 and tel["theta2_hat"][20] == -0.25
    assert tel["D1_hat"][10] == 1.0 and tel["Xi_hat"][10] == 2.0
    assert tel["xi_hat"][20] == 3.0 and tel["z2"][20] == -4.0
    assert np.count_nonzero(np.isfinite(tel["z1"])) == 2
    assert np.count_nonzero(np.isfinite(tel["theta1_hat"])) == 2
    assert rec.steps == 20


@pytest.mark.parametrize("suffix, limit, frames", [(".asc", 50_000, 20_000),
                                                   (".blf", 600_000, 200_000)])
def test_the_log_stops_at_its_cap_and_counts_the_rest(tmp_path, capsys, suffix, limit, frames):
    log = tmp_path / f"log{suffix}"
    rec = _Recorder(None, log, limit, P.Link(PROTO), n=10)
    with can.Logger(str(log)) as writer:
        rec.writer = writer
        for i in range(frames):
            rec.on_message_received(can.Message(arbitration_id=0x7F0, is_extended_id=False,
                                                data=bytes(8), timestamp=i * 1e-4))
    assert rec.capped and rec.written + rec.not_written == rec.frames == frames
    assert rec.not_written > 0 and rec.written > 300
    assert rec.rejected["foreign_id"] == frames
    assert "reached its cap" in capsys.readouterr().err
    with can.LogReader(str(log)) as reader:
        assert sum(1 for _ in reader) == rec.written       # complete up to the cap
    assert log.stat().st_size <= limit                       # under the cap, not just near it


def config(**changes):
    base = RunConfig(scenario_text='name = "x"\n', scenario_source="x.toml", run=1, fs_hz=1000.0,
                     watchdog_periods=20, bus=BusSpec("remote", "ws://127.0.0.1:1/"),
                     key_file="/nonexistent.key")
    return dataclasses.replace(base, **changes)


@pytest.mark.parametrize("window", [None, (2.0, 0.5)])
def test_run_configuration_round_trips_and_is_written_once(tmp_path, window):
    cfg = config(freshness_window_s=window)
    path = tmp_path / "run.json"
    write_run_config(path, cfg)
    assert read_run_config(path) == cfg
    assert (path.stat().st_mode & 0o777) == 0o600
    with pytest.raises(FileExistsError):
        write_run_config(path, cfg)


@pytest.mark.parametrize("change", [dict(fs_hz=2000.0), dict(run=2), dict(watchdog_periods=5),
                                    dict(auth=False), dict(scenario_text='name = "y"\n')])
def test_the_hash_covers_what_both_nodes_must_agree_on(change):
    dbc = P.default_dbc_path().read_bytes()
    assert config().config_hash(dbc) != config(**change).config_hash(dbc)
    assert config().config_hash(dbc) != config().config_hash(dbc + b" ")


def test_the_hash_ignores_what_only_one_node_uses():
    dbc = P.default_dbc_path().read_bytes()
    assert config().config_hash(dbc) == config(law="discrete", arith="fixed", mode="realtime",
                                               duration_s=3.0).config_hash(dbc)
