"""The packed signals (common/signals.py) and the writer's stream: what the writer process
makes of a node's packed tick is exactly what the node recorded itself before it packed
them, message for message and byte for byte; the real writer makes them and its finished
file at the end, and the stream file of a writer killed before still gives them (iter_file
makes them, recover finishes it)."""

from __future__ import annotations

import os
import time
import types

import numpy as np
import orjson
import pytest

from cloudwing.common import signals
from cloudwing.common.channels import PACKED, RAW, SIGNALS
from cloudwing.common.recorder import (
    BAD_FRAMES_META,
    CUT_SHORT_META,
    PACKED_TOPIC,
    PART_SUFFIX,
    UNFINISHED_META,
    Recorder,
    RecordingError,
    finished,
    iter_file,
    read_metadata,
    recover,
)

J = orjson.OPT_SERIALIZE_NUMPY

# The messages the nodes wrote before they packed them (the code of b711312, its own
# telemetry functions, on the inputs of _inputs()).
GOLDEN = {
    "truth": b'{"tick":42,"t_s":0.84,"state":{"u_m_s":-0.5,"v_m_s":-0.4,"w_m_s":-0.3,"p_rad_s":-0.0,"q_rad_s":-0.09999999999999998,"r_rad_s":0.0,"phi_rad":0.10000000000000009,"theta_rad":0.20000000000000007,"psi_rad":0.30000000000000004,"north_m":0.4,"east_m":0.5,"down_m":0.6000000000000001,"omega_prop_rad_s":0.7000000000000002,"elevator_rad":0.8,"aileron_rad":0.9000000000000001,"rudder_rad":1.0},"h_m":-0.6000000000000001,"h_ref_m":110.0,"airspeed_m_s":2.4408482142857144}',  # noqa: E501
    "sensors": b'{"tick":42,"y":{"p_rad_s":0.14285714285714285,"q_rad_s":0.21428571428571427,"r_rad_s":0.32142857142857145,"phi_rad":0.48214285714285715,"theta_rad":0.7232142857142857,"psi_rad":1.0848214285714286,"h_m":1.6272321428571428,"airspeed_m_s":2.4408482142857144,"alpha_rad":3.6612723214285716,"beta_rad":null,"v_m_s":8.237862723214286}}',  # noqa: E501
    "actuators": b'{"tick":42,"u_a":{"elevator_rad":0.25,"aileron_rad":-0.125,"rudder_rad":1e-300,"throttle_nd":0.5},"ba_tick":41,"ba_index":2,"acked_tick":41,"ack":0,"on_time":1,"safe_mode":true,"latency_us":812.25}',  # noqa: E501
    "actuators_late": b'{"tick":42,"u_a":{"elevator_rad":0.25,"aileron_rad":-0.125,"rudder_rad":1e-300,"throttle_nd":0.5},"ba_tick":41,"ba_index":2,"acked_tick":-1,"ack":0,"on_time":0,"safe_mode":true}',  # noqa: E501
    "estimate": b'{"tick":42,"mu":1,"x_lon":{"w_m_s":-3.0,"q_rad_s":-2.875,"theta_rad":-2.75,"z_down_m":-2.625},"x_lat":{"v_m_s":-0.5,"p_rad_s":-0.375,"r_rad_s":-0.25,"phi_rad":-0.125},"P_lon_diag":[-2.5,-1.875,-1.25,-0.625],"P_lat_diag":[0.0,0.625,1.25,1.875],"h_hat_m":99.5,"psi_hat_rad":3.25}',  # noqa: E501
    "references": b'{"tick":42,"h_ref_m":110.0,"theta_ref_rad":0.0625,"phi_ref_rad":-0.03125}',
    "mpc": b'{"tick":42,"controller":"mpc","sequence":{"elevator_rad":[0.0,1.3333333333333333,2.6666666666666665],"aileron_rad":[0.3333333333333333,1.6666666666666667,3.0],"rudder_rad":[0.6666666666666666,2.0,3.3333333333333335],"throttle_nd":[1.0,2.3333333333333335,3.6666666666666665]},"status":"solved_closed_form","solve_us":17.5}',  # noqa: E501
    "bc": b'{"tick":42,"acked_tick":41,"ack":0,"bc_tick":40,"bc_index":2,"u_kf":{"elevator_rad":0.25,"aileron_rad":-0.125,"rudder_rad":1e-300,"throttle_nd":0.5}}',  # noqa: E501
    "decision": b'{"tick":9,"channel":"control","outcome":"delayed","delay_s":0.045,"release_tick":11}',  # noqa: E501
}


class Capture:
    """A recorder that keeps what the node hands it (for the node-side calls alone)."""

    def __init__(self) -> None:
        self.frames: list[tuple[int, int, bytes, int]] = []
        self.plain: list[tuple[str, int, object]] = []
        self.held: list[tuple[str, int, object]] = []
        self.held_packed: list[tuple[int, int, bytes, int]] = []

    def write_all(self, msgs, packed=()) -> None:
        self.plain += msgs
        self.frames += packed

    def hand(self) -> None:
        self.write_all(self.held, self.held_packed)
        self.held, self.held_packed = [], []


def _tick(rec, *args) -> None:
    """A UAV tick's records, held and handed, as the UAV node does once its ACK is out."""
    from cloudwing.uav_node.telemetry import hold_tick

    hold_tick(rec, *args)
    rec.hand()


def _bytes(msgs: list[tuple[str, object]]) -> list[tuple[str, bytes]]:
    return [(t, m if isinstance(m, bytes) else orjson.dumps(m, option=J)) for t, m in msgs]


def _expanded(cap: Capture) -> list[tuple[str, bytes]]:
    out = []
    for kind, _, payload, messages in cap.frames:
        msgs = _bytes(signals.expand(kind, payload))
        assert len(msgs) == messages          # the node counts what the writer makes
        out += msgs
    return out


def _uav():
    x = np.array([0.1 * i - 0.5 for i in range(16)])
    x[3] = -0.0
    y = np.array([1.5 ** i / 7 for i in range(11)])
    y[9] = float("nan")
    u = np.array([0.25, -0.125, 1e-300, 0.5])
    return types.SimpleNamespace(x=x, y=y, u_a=u, safe_mode=np.bool_(True),
                                 ba=types.SimpleNamespace(tick=np.int64(41), index=np.int64(2)))


def test_the_uav_holds_its_tick_for_the_hand_after_its_ack():
    """hold_tick only holds (#13): the node hands once its ACK is out, a fleet's emulator
    once all its ACKs are."""
    from cloudwing.uav_node.telemetry import hold_tick

    cap = Capture()
    hold_tick(cap, 0, 0, 0.02, _uav(), b"ack", 0, 110.0, True, 5.0)
    assert cap.plain == [] and cap.frames == []
    assert cap.held == [("/uav/tx/ack", 0, b"ack")] and len(cap.held_packed) == 1


@pytest.mark.parametrize("acked,on_time,latency,want", [
    (41, True, 812.25, "actuators"), (-1, False, float("nan"), "actuators_late")])
def test_the_uavs_packed_tick_is_what_it_recorded_before(acked, on_time, latency, want):
    cap = Capture()
    _tick(cap, 840_000_000, 42, 0.02, _uav(), b"ack-bytes", acked, 110.0, on_time, latency)
    assert cap.plain == [("/uav/tx/ack", 840_000_000, b"ack-bytes")]
    assert _expanded(cap) == [("/uav/truth", GOLDEN["truth"]),
                              ("/uav/sensors", GOLDEN["sensors"]),
                              ("/uav/actuators", GOLDEN[want])]
    assert cap.frames[0][1] == 840_000_000


@pytest.mark.parametrize("raw", [b"\x02control", None])
def test_the_clouds_packed_ticks_are_what_it_recorded_before(raw):
    from cloudwing.cloud_node.cloud import BcTick, CloudTick
    from cloudwing.cloud_node.telemetry import hold_bc, hold_control

    s = np.arange(52, dtype=float) / 8 - 3
    seq = np.arange(12, dtype=float).reshape(3, 4) / 3
    ct = CloudTick(42, 1, seq, 110.0, 99.5, 0.0625, -0.03125, 3.25, s, "solved_closed_form")
    cap = Capture()
    hold_control(cap, 7, ct, "mpc", 17.5, raw)
    hold_bc(cap, 7, BcTick(42, 41, 0, 40, 2, np.array([0.25, -0.125, 1e-300, 0.5]), s))
    assert not cap.plain and not cap.frames       # held: nothing recorded before hand()
    cap.hand()
    assert cap.plain == ([("/cloud/tx/control", 7, raw)] if raw else [])
    assert _expanded(cap) == [("/cloud/estimate", GOLDEN["estimate"]),
                              ("/cloud/references", GOLDEN["references"]),
                              ("/cloud/mpc", GOLDEN["mpc"]), ("/cloud/bc", GOLDEN["bc"])]


def test_the_estimate_packs_the_cloud_ticks_own_views():
    from cloudwing.cloud_node.cloud import CloudTick
    from cloudwing.cloud_node.telemetry import _EST

    s = np.random.default_rng(1).normal(size=52)
    ct = CloudTick(0, 1, np.zeros((1, 4)), 0.0, 0.0, 0.0, 0.0, 0.0, s, "")
    assert np.array_equal(s[_EST], np.concatenate([ct.x_lon, ct.x_lat, ct.P_lon_diag,
                                                   ct.P_lat_diag]))
    assert len(_EST) == signals.N_EST


def test_the_relays_packed_decisions_are_what_it_recorded_before():
    from cloudwing.netem.relay_core import Decision

    b = signals.pack_decisions([Decision("control", 9, "delayed", 0.045, 11),
                                Decision("ack", -1, "undecodable")])
    assert _bytes(signals.expand(signals.DECISIONS, b)) == [
        ("/relay/decisions", GOLDEN["decision"]),
        ("/relay/decisions", b'{"tick":-1,"channel":"ack","outcome":"undecodable",'
                             b'"delay_s":0.0,"release_tick":-1}')]


def test_packing_refuses_a_wrong_type_or_size_and_expanding_a_bad_frame():
    from cloudwing.netem.relay_core import Decision

    with pytest.raises(ValueError, match="needs 16 float64 numbers"):
        signals.pack_uav_tick(0, 0.02, np.zeros(15), np.zeros(11), np.zeros(4), -1, -1, -1,
                              False, False, 0.0, 0.0)
    with pytest.raises(ValueError, match="float64"):
        signals.pack_bc(0, 0, 0, 0, 0, np.zeros(4, dtype=np.int64))
    good = signals.pack_decisions([Decision("ack", 1, "dropped")])
    bc = signals.pack_bc(0, 0, 0, 0, 0, np.zeros(4))
    for kind, payload in ((9, good), (signals.DECISIONS, good[:-3]),
                          (signals.UAV_TICK, b"x" * 40), (signals.BC, bc + b"\0"),
                          (signals.DECISIONS, good[:-9] + b"\xff\xff" + good[-7:])):
        with pytest.raises(signals.PackedError):
            signals.expand(kind, payload)


def test_the_names_agree_with_the_flight_model_and_the_relay():
    from cloudwing.common.flight_model import D
    from cloudwing.common.measurement import Y_VA
    from cloudwing.netem.profile import CHANNEL_NAMES

    assert signals._D == D and signals._VA == Y_VA
    from cloudwing.common import flight_model as fm
    from cloudwing.common import wellknown

    assert (wellknown.PHI, wellknown.THETA, wellknown.PSI, wellknown.N, wellknown.E,
            wellknown.D) == (fm.PHI, fm.THETA, fm.PSI, fm.N, fm.E, fm.D)
    assert signals.CHANNELS == CHANNEL_NAMES
    assert signals.PACKED_TOPICS == set(PACKED) and len(PACKED) == len(set(PACKED))


VIEW = types.SimpleNamespace(origin_lat_deg=44.974, origin_lon_deg=-93.2277,
                             origin_alt_m=256.0, every_ticks=5)


def _recorder(path, **kw):
    """A UAV's recorder: its ACK, its packed signals and, made from them by the writer
    (``VIEW_META``), the aircraft on the map and in 3D every VIEW.every_ticks ticks."""
    from cloudwing.common import wellknown
    from cloudwing.uav_node.telemetry import declare_view

    rec = Recorder(path, "t", announce=False, time_origin_ns=1000, **kw)
    rec.raw("/uav/tx/ack", RAW["/uav/tx/ack"][1], fields=False)
    for topic in signals.UAV_TOPICS:
        rec.signal(topic, SIGNALS[topic][1])
    for topic, name in zip(signals.VIEW_TOPICS, ("foxglove.LocationFix",
                                                    "foxglove.FrameTransform"), strict=True):
        schema = wellknown.SCHEMAS[name]
        rec.typed(topic, name, schema.encoding, schema.data, schema.encoding)
    declare_view(rec, VIEW)
    rec.signal("/plain", {"type": "object"})
    return rec


def _aircraft(k, t, x):
    """What the UAV recorded itself of the aircraft at tick k before the writer made it
    (the code of 4c07b72: wellknown's functions on its state, at the same log time)."""
    from cloudwing.common import wellknown

    if k % VIEW.every_ticks:
        return []
    origin = (VIEW.origin_lat_deg, VIEW.origin_lon_deg, VIEW.origin_alt_m)
    return [("/uav/location", t, wellknown.location_fix(t, x, origin)),
            ("/uav/pose", t, wellknown.frame_transform(t, x))]


def _fly(rec, ticks, bad_at=-1):
    """``ticks`` UAV ticks into ``rec``, each with a plain message; what a reader should
    get (topic, log time, bytes), in the order the node wrote them."""
    want = []
    for k in range(ticks):
        uav = _uav()
        uav.x[0] = k
        cap = Capture()
        _tick(cap, k, k, 0.02, uav, bytes([k % 256]), k, 110.0, True, 5.0)
        _tick(rec, k, k, 0.02, uav, bytes([k % 256]), k, 110.0, True, 5.0, VIEW)
        want += [("/uav/tx/ack", k + 1000, bytes([k % 256]))]
        want += _aircraft(k, k + 1000, uav.x)
        want += [(t, k + 1000, m) for t, m in _expanded(cap)]
        rec.write("/plain", k, {"k": k})
        want.append(("/plain", k + 1000, orjson.dumps({"k": k})))
        if k == bad_at:
            rec.write_all((), ((signals.UAV_TICK, k, b"cut short", 3),))
    return want


def _by_topic(rows):
    out: dict[str, list] = {}
    for topic, t, data in rows:
        out.setdefault(topic, []).append((t, data))
    return out


def test_the_writer_makes_the_messages_at_the_end_in_the_nodes_order(tmp_path):
    """A real writer process: each packed frame's messages at the frame's log time, in the
    order the node wrote them, among its other messages; neither the stream nor the frames
    are left in the finished file; a frame it cannot read is left out whole, the rest
    recorded, and the file says so."""
    rec = _recorder(tmp_path / "x.mcap")
    want = _fly(rec, 300, bad_at=150)
    rec.close()
    # the node counts what the writer makes of its frames, the aircraft every 5 ticks too
    assert rec.error is None and rec.written == 300 * 5 + 2 * 300 // 5 + 3
    assert finished(tmp_path / "x.mcap")
    got = [(topic, t, bytes(data)) for topic, _, t, data, _ in iter_file(tmp_path / "x.mcap")]
    assert got == want
    bad = read_metadata(tmp_path / "x.mcap")[BAD_FRAMES_META]
    assert bad["frames"] == "1" and "PackedError" in bad["first"], bad
    from mcap.reader import make_reader

    with (tmp_path / "x.mcap").open("rb") as fh:
        topics = {c.topic for c in make_reader(fh).get_summary().channels.values()}
    assert topics == {"/uav/tx/ack", "/plain", *signals.UAV_TOPICS, "/uav/location",
                      "/uav/pose"}
    assert not (tmp_path / f"x.mcap{PART_SUFFIX}").exists()


def test_the_aircraft_is_made_only_where_its_channels_are_declared(tmp_path):
    """View's topics are the declared ones; a recording with the map's origin but not the
    aircraft's channels keeps every tick's signals (no aircraft), not a bad frame each."""
    from cloudwing.common import wellknown
    from cloudwing.uav_node.telemetry import declare_view

    view = wellknown.View(wellknown.view_metadata(VIEW))
    assert [t for t, _ in view.messages(0, 0, _uav().x)] == list(signals.VIEW_TOPICS)
    assert view.messages(1, 0, _uav().x) == []
    rec = Recorder(tmp_path / "x.mcap", "t", announce=False)
    for topic in signals.UAV_TOPICS:
        rec.signal(topic, SIGNALS[topic][1])
    rec.raw("/uav/tx/ack", fields=False)
    declare_view(rec, VIEW)
    for k in range(20):
        _tick(rec, k, k, 0.02, _uav(), b"a", k, 110.0, True, 5.0)
    rec.close()
    got = _by_topic([(t, lt, d) for t, _, lt, d, _ in iter_file(tmp_path / "x.mcap")])
    assert len(got["/uav/truth"]) == 20 and "/uav/location" not in got
    assert BAD_FRAMES_META not in read_metadata(tmp_path / "x.mcap")


def test_past_its_memory_the_writer_reads_its_stream_back_from_the_file(tmp_path):
    """A stream larger than the writer keeps in memory (a long real-time flight) is read
    back from the stream file at the end: the same messages."""
    rec = _recorder(tmp_path / "y.mcap", memory_max=10_000)
    want = _fly(rec, 300)
    rec.close()
    assert rec.error is None and rec.sent_bytes > 10 * 10_000
    got = [(topic, t, bytes(data)) for topic, _, t, data, _ in iter_file(tmp_path / "y.mcap")]
    assert got == want


def _kill_writer_mid_flight(path, ticks):
    """A writer SIGKILLed once its stream file holds a chunk of the node's frames: what
    the node wrote, by topic."""
    import signal

    rec = _recorder(path, flush_every_s=0.05)
    rec.add_metadata("scenario", {"json": "{}"})
    want = _by_topic(_fly(rec, ticks))
    rec._flush(block=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:   # until the writer has closed a chunk of frames
        time.sleep(0.3)
        try:
            if any(t == "/uav/truth" for t, *_ in iter_file(path)):
                break
        except Exception:
            continue
    os.kill(rec._proc.pid, signal.SIGKILL)
    rec._proc.wait()
    rec.close()
    return want


def test_a_killed_writers_stream_file_gives_the_signals_and_is_recovered(tmp_path):
    """The writer SIGKILLed before the end: its file is the stream, cut short; the reader
    makes every complete chunk's messages and signals, each once, and ``recover`` makes a
    finished file of the same messages, which says it was cut short."""
    path = tmp_path / "x.mcap"
    want = _kill_writer_mid_flight(path, 400)
    assert not finished(path)
    got = _by_topic([(t, lt, bytes(d)) for t, _, lt, d, _ in iter_file(path)])
    assert got["/uav/truth"], "no signals made from the stream"
    assert got["/uav/location"] and got["/uav/pose"]
    for topic in ("/uav/tx/ack", "/plain", *signals.UAV_TOPICS, "/uav/location", "/uav/pose"):
        # a prefix, none twice
        assert got[topic] == want[topic][:len(got[topic])], topic
    assert read_metadata(path)["scenario"] == {"json": "{}"}      # from the stream
    out = tmp_path / "whole.mcap"
    assert recover(path, out) > 0
    assert finished(out)
    assert _by_topic([(t, lt, bytes(d)) for t, _, lt, d, _ in iter_file(out)]) == got
    meta = read_metadata(out)
    assert "recover" in meta[CUT_SHORT_META]["reason"] and meta["scenario"] == {"json": "{}"}
    assert UNFINISHED_META not in meta       # the node's end is unknown, not missing
    from cloudwing.deploy.runs.flightlog import load

    assert load(out).truncated == ["whole.mcap"]     # report warns and lists it
    with pytest.raises(RecordingError, match="already a finished recording"):
        recover(out, tmp_path / "again.mcap")


def test_a_packed_kind_with_an_undeclared_topic_fails_in_the_node(tmp_path):
    rec = Recorder(tmp_path / "x.mcap", "t", announce=False)
    rec.raw("/uav/tx/ack")
    try:
        with pytest.raises(KeyError, match="undeclared topics.*'/uav/truth'"):
            rec.write_all((), ((signals.UAV_TICK, 0, b"", 3),))
    finally:
        rec.close()


def _uav_frames(ticks):
    """(log time, payload) of ``ticks`` UAV tick frames, and each tick's /uav/truth bytes."""
    frames, truths = [], []
    for k in range(ticks):
        uav = _uav()
        uav.x[0] = k
        cap = Capture()
        _tick(cap, k, k, 0.02, uav, b"", k, 110.0, True, 5.0)
        frames.append((k, cap.frames[0][2]))
        truths.append((k, _expanded(cap)[0][1]))
    return frames, truths


def _stream_of(frames):
    """A node's stream of three JSON channels and ``frames`` UAV frames, and the frames a
    reader of it must give (built here, not by the code under test)."""
    from cloudwing.common import recorder

    stream, want = bytearray(), []
    for i, topic in enumerate(signals.UAV_TOPICS):
        body = {"id": i + 1, "topic": topic, "schema": {"type": "object"}}
        data = orjson.dumps(body)
        stream += recorder._CTL.pack(recorder.K_JSON, len(data)) + data
        want.append((recorder.K_JSON, 0, 0, body))
    for t, payload in frames:
        stream += recorder._MSG.pack(recorder.K_PACKED, signals.UAV_TICK, t, len(payload))
        stream += payload
        want.append((recorder.K_PACKED, signals.UAV_TICK, t, payload))
    return bytes(stream), want


def test_frames_come_out_whole_however_the_stream_is_cut():
    """The writer's reads and a stream file's messages cut the stream anywhere: every cut
    gives the frames the node sent; a stream cut short, its whole frames."""
    import random

    from cloudwing.common import recorder

    stream, want = _stream_of(_uav_frames(20)[0])
    rnd = random.Random(13)
    for _ in range(50):
        cuts = sorted(rnd.sample(range(1, len(stream)), rnd.randint(1, 40)))
        fr, got = recorder.Frames(), []
        for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
            got += fr.feed(stream[a:b])
        assert got == want and fr.rest == b""
    fr = recorder.Frames()
    last = recorder._MSG.size + len(want[-1][3])
    assert fr.feed(stream[:-3]) == want[:-1] and len(fr.rest) == last - 3


def test_past_its_memory_the_stream_is_read_back_from_its_file(tmp_path):
    """The writer's stream past its memory (a long real-time flight): read back from the
    stream file it holds open, even once the path holds another file."""
    from cloudwing.common import recorder

    stream, _ = _stream_of(_uav_frames(100)[0])
    path = tmp_path / "s.mcap"
    st = recorder._Stream(str(path), "t", 4096, "lz4", memory_max=5_000)
    pieces = [stream[i:i + 999] for i in range(0, len(stream), 999)]
    for piece in pieces:
        st.add(piece)
    st.writer.close()
    assert st.kept is None and len(stream) > 5_000
    path.rename(tmp_path / "moved.mcap")
    path.write_bytes(b"another file")
    assert list(st.pieces()) == pieces


def test_a_writer_killed_while_it_finished_leaves_its_whole_stream(tmp_path):
    """A real writer process killed while it made the finished file: the stream file is
    whole (closed before), the half-made finished file lies beside it, the reader gives
    every message, and ``recover`` then makes the finished file and removes the half."""
    import subprocess
    import sys

    frames, truths = _uav_frames(300)
    stream, _ = _stream_of(frames)
    path = tmp_path / "cut.mcap"
    (tmp_path / "stream.bin").write_bytes(stream)
    script = f"""
import sys, time
from cloudwing.common import recorder
data = open({str(tmp_path / "stream.bin")!r}, "rb").read()
st = recorder._Stream({str(path)!r}, "t", 4096, "lz4", 1 << 20)
for i in range(0, len(data), 777):
    st.add(data[i:i + 777])
st.writer.close()
def pieces():
    yield from st.pieces()
    print("finishing", flush=True)
    time.sleep(60)
recorder.finish(pieces(), {str(path)!r}, "t")
"""
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "finishing"
    finally:
        proc.kill()
        proc.wait()
    part = tmp_path / f"cut.mcap{PART_SUFFIX}"
    assert part.exists() and not finished(path)
    got = [(t, bytes(d)) for topic, _, t, d, _ in iter_file(path) if topic == "/uav/truth"]
    assert got == truths
    assert recover(path, path) == len(stream)
    assert finished(path) and not part.exists()
    # its writer had closed the stream (the node's pipe closed): whole, so not cut short;
    # but the stream holds no end of its node, so the node died
    meta = read_metadata(path)
    assert UNFINISHED_META in meta and CUT_SHORT_META not in meta, meta
    assert [(t, bytes(d)) for topic, _, t, d, _ in iter_file(path)
            if topic == "/uav/truth"] == truths


def test_a_finish_that_fails_leaves_no_half_file(tmp_path):
    from cloudwing.common import recorder

    def pieces():
        yield _stream_of(_uav_frames(3)[0])[0]
        raise OSError(28, "No space left on device")
    with pytest.raises(OSError, match="No space"):
        recorder.finish(pieces(), tmp_path / "x.mcap", "t")
    assert list(tmp_path.iterdir()) == []


def _quietly(read, path):
    """What ``read`` gives of a file its writer has not yet begun (nothing)."""
    try:
        return list(read(path))
    except Exception:
        return []


def test_recover_leaves_a_stream_that_is_still_being_written_alone(tmp_path):
    """A writer in flight holds its stream file: recover refuses it, and the flight's
    recording is whole at its end."""
    rec = _recorder(tmp_path / "x.mcap", flush_every_s=0.05)
    want = _fly(rec, 50)
    rec._flush(block=True)
    deadline = time.monotonic() + 30
    while not any(t == "/uav/truth" for t, *_ in _quietly(iter_file, tmp_path / "x.mcap")):
        assert time.monotonic() < deadline, "the writer never filed its stream"
        time.sleep(0.1)
    try:
        with pytest.raises(RecordingError, match="still being written"):
            recover(tmp_path / "x.mcap", tmp_path / "x.mcap")
    finally:
        rec.close()
    got = [(topic, t, bytes(data)) for topic, _, t, data, _ in iter_file(tmp_path / "x.mcap")]
    assert got == want


def test_a_killed_writers_file_of_the_frames_before_the_stream_gives_each_tick_once(tmp_path):
    """A file of 41f5ecd-32f8d38 (frames filed on /cloudwing/packed) whose writer was killed
    while it made their JSON messages: the reader gives each tick's messages once, from
    the frames."""
    from mcap.writer import CompressionType, Writer

    frames, truths = _uav_frames(300)
    path = tmp_path / "cut.mcap"
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=4096, compression=CompressionType.NONE)
        w.start("cloudwing", "test")
        packed = w.register_channel(PACKED_TOPIC, "cloudwing.packed", 0)
        sid = w.register_schema("/uav/truth", "jsonschema", b"{}")
        truth = w.register_channel("/uav/truth", "json", sid)
        for t, payload in frames:
            w.add_message(packed, t, bytes((signals.UAV_TICK,)) + payload, t)
        for t, data in truths[:150]:              # made before the writer was killed
            w.add_message(truth, t, data, t)
        fh.flush()                                # no finish(): no summary, no footer
        cut = fh.tell()
    with path.open("r+b") as fh:
        fh.truncate(cut)
    got = [(t, bytes(d)) for topic, _, t, d, _ in iter_file(path) if topic == "/uav/truth"]
    assert len(got) == len({t for t, _ in got}) > 0          # none twice
    assert got == truths[:len(got)]


def test_a_full_disk_stops_the_recording_not_the_node(tmp_path):
    """The writer's file cannot grow (a file-size limit: the disk full): it says so once,
    points at recover, still reads all its node sends (the node never waits on it) and
    exits 1 without a traceback."""
    import resource
    import signal
    import subprocess
    import sys

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (30_000, 30_000))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)     # EFBIG, as a full disk's ENOSPC

    stream, _ = _stream_of(_uav_frames(2000)[0])
    path = tmp_path / "full.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "cloudwing.common.recorder", str(path),
                             "t", "0.05", "4096", "lz4"], stdin=subprocess.PIPE,
                            stderr=subprocess.PIPE, preexec_fn=limited)
    try:
        for i in range(0, len(stream), 20_000):
            proc.stdin.write(stream[i:i + 20_000])
            proc.stdin.flush()
            time.sleep(0.02)
        proc.stdin.close()            # all of it was taken: the writer kept reading
        err = proc.stderr.read().decode()
        assert proc.wait(30) == 1
    finally:
        proc.kill()
    assert "cannot write" in err or "could not finish" in err, err
    assert f"cloudwing recover {path}" in err, err
    assert "Traceback" not in err and "panicked" not in err, err
    assert not (tmp_path / f"full.mcap{PART_SUFFIX}").exists()


def test_recover_says_a_damaged_stream_in_one_line(tmp_path):
    """Bytes that are not a node's frames (a node's bug, a damaged disk) in a stream file:
    recover names the file and leaves it as it was, no half file beside it."""
    from cloudwing.common import recorder

    stream, _ = _stream_of(_uav_frames(5)[0])
    path = tmp_path / "bad.mcap"
    st = recorder._Stream(str(path), "t", 4096, "lz4", 1 << 20)
    st.add(stream)
    st.add(b"\x09 not a frame at all")
    st.writer.close()
    os.close(st.fd)          # its writer gone: the lock with it
    before = path.read_bytes()
    with pytest.raises(RecordingError, match="bad.mcap: its stream is damaged after"):
        recover(path, path)
    assert path.read_bytes() == before and not (tmp_path / f"bad.mcap{PART_SUFFIX}").exists()
