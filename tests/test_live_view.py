"""Issue #13: watch a flight live in Foxglove; recordings in Foxglove's well-known schemas.

Real processes: a relay, a Cloud and a UAV over Zenoh with TLS; a real WebSocket client
speaking ``foxglove.sdk.v1`` to the UAV's live view; the recording read back with the
``mcap`` library and decoded against the protobuf schemas it carries.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from cloudwing.common.flight_model import PHI, PSI, THETA, D, E, N
from cloudwing.common.live import parse_endpoint
from cloudwing.common.scenario import load_scenario
from cloudwing.common.wellknown import enu_quaternion, geodetic
from cloudwing.deploy.launch.stack import free_port, start_stack
from tests.distributed import fly_distributed
from tests.foxglove_client import watch

REAL = [pytest.mark.zenoh, pytest.mark.slow]       # real processes

LAYOUT = Path(__file__).resolve().parents[1] / "deploy" / "foxglove" / "cloudwing.json"
VIEW = load_scenario("paper").view
ORIGIN = (VIEW.origin_lat_deg, VIEW.origin_lon_deg, VIEW.origin_alt_m)


def _seen_enough(got: dict[str, list]) -> bool:
    truth = got["/uav/truth"]
    return (len(truth) >= 50 and (truth[-1][0] - truth[0][0]) >= 1e9
            and len(got["/uav/location"]) >= 10
            and any("t =" in log.message for _, log in got["/log"]))


@REAL[0]
@REAL[1]
def test_the_live_view_serves_altitude_the_map_and_the_logs(tmp_path):
    port = free_port()
    st = start_stack(["--duration-s", "14", "--loss-rate", "0.3"], "realtime", free_port(),
                     tmp_path, uav_extra=["--live-view", str(port), "--no-record"],
                     cloud_extra=["--no-record"], relay_extra=["--no-record"])
    try:
        # Until a second of flight and a progress line (every 5 s of flight) have come,
        # bounded by the flight: a slow start-up must not eat the window.
        got = watch(f"ws://127.0.0.1:{port}", ["/uav/truth", "/uav/location", "/log"], 40.0,
                    until=_seen_enough)
    finally:
        st.stop()
    truth, fixes, logs = got["/uav/truth"], got["/uav/location"], got["/log"]
    span_s = (truth[-1][0] - truth[0][0]) / 1e9 if truth else 0.0
    assert span_s >= 1.0 and len(truth) >= 50, (len(truth), span_s)
    assert abs(truth[-1][0] / 1e9 - time.time()) < 60        # real time, not 1970
    assert all(abs(m["h_m"] - 100.0) < 30.0 for _, m in truth)
    assert len(fixes) >= 10
    for _, fix in fixes:
        assert abs(fix.latitude - ORIGIN[0]) < 0.05 and abs(fix.longitude - ORIGIN[1]) < 0.05
        assert abs(fix.altitude - (ORIGIN[2] + 100.0)) < 30.0
    assert logs and all(log.name.startswith("uav") and log.message for _, log in logs)
    assert any("t =" in log.message for _, log in logs)     # the progress line, live


def _decoded(path: Path, topics: list[str]) -> dict[str, list]:
    out: dict[str, list] = {t: [] for t in topics}
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, msg, proto in reader.iter_decoded_messages(topics=topics):
            assert schema.encoding == "protobuf" and schema.name.startswith("foxglove.")
            out[channel.topic].append((msg.log_time, proto))
    return out


def _json(path: Path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    with path.open("rb") as fh:
        for _s, channel, msg in make_reader(fh).iter_messages():
            if channel.message_encoding == "json":
                out.setdefault(channel.topic, []).append(json.loads(msg.data))
    return out


@REAL[0]
@REAL[1]
def test_recordings_carry_the_well_known_schemas_and_fill_every_layout_panel(tmp_path):
    t_start = time.time()
    res = fly_distributed(["--duration-s", "12", "--loss-rate", "0.3", "--seed", "4"],
                          "lockstep", tmp_path)
    assert res["rc"] == 0
    uav = _decoded(tmp_path / "uav.mcap", ["/uav/location", "/uav/pose", "/log"])
    cloud = _decoded(tmp_path / "cloud.mcap", ["/log"])
    signals = {**_json(tmp_path / "uav.mcap"), **_json(tmp_path / "cloud.mcap")}
    truth = {m["tick"]: m for m in signals["/uav/truth"]}
    every = VIEW.every_ticks
    assert len(uav["/uav/location"]) == len(uav["/uav/pose"]) == 600 // every
    # lockstep log times count from the flight's real start, the same in every file
    first = uav["/uav/location"][0][0]
    assert abs(first / 1e9 - t_start) < 120
    origin = int((tmp_path / "time_origin_ns").read_text())
    for i, ((t_fix, fix), (t_pose, pose)) in enumerate(zip(uav["/uav/location"],
                                                          uav["/uav/pose"], strict=True)):
        k = i * every
        assert t_fix == t_pose == origin + k * 20_000_000
        s = truth[k]["state"]
        x = [0.0] * 16
        for idx, key in ((N, "north_m"), (E, "east_m"), (D, "down_m"), (PHI, "phi_rad"),
                         (THETA, "theta_rad"), (PSI, "psi_rad")):
            x[idx] = s[key]
        lat, lon, alt = geodetic(x[N], x[E], x[D], *ORIGIN)
        assert (fix.latitude, fix.longitude, fix.altitude) == pytest.approx((lat, lon, alt))
        tr, q = pose.translation, pose.rotation
        assert (tr.x, tr.y, tr.z) == pytest.approx((x[E], x[N], -x[D]))
        assert (q.x, q.y, q.z, q.w) == pytest.approx(enu_quaternion(x[PHI], x[THETA], x[PSI]))
        assert pose.parent_frame_id == "world" and pose.child_frame_id == "uav"
    for logs, who in ((uav["/log"], "uav"), (cloud["/log"], "cloud")):
        assert logs and all(lg.name.startswith(who) and lg.message for _, lg in logs)
        assert all(abs(t / 1e9 - t_start) < 120 for t, _ in logs)
    _every_hop_is_readable(tmp_path)
    # every panel of the layout has data in this run's recordings
    layout = json.loads(LAYOUT.read_text())
    for pid, cfg in layout["configById"].items():
        # the toolbar's title: Foxglove's key and Lichtblick's (a Plot's "title" is neither)
        assert cfg["foxglovePanelTitle"] == cfg["lichtblickPanelTitle"] != "", pid
        if pid.startswith("Plot!"):
            # series that can coincide (Ba and Bc, h and h_hat) stay apart by width or colour
            looks = [(p.get("color"), p.get("lineSize")) for p in cfg["paths"]]
            assert len(set(looks)) == len(looks), pid
            for path in cfg["paths"]:
                topic, _, field = path["value"].partition(".")
                msgs = signals[topic]
                vals = [_field(m, field) for m in msgs]
                assert any(v is not None and math.isfinite(v) for v in vals), path["value"]
        elif pid.startswith("map!"):
            assert uav[cfg["followTopic"]]
        elif pid.startswith("3D!"):
            assert all(uav[t] for t in cfg["topics"]) and cfg["followTf"] == "uav"
        elif pid.startswith("RosOut!"):
            assert uav[cfg["topicToRender"]] and cloud[cfg["topicToRender"]]
        else:
            raise AssertionError(f"a panel this test does not check: {pid}")


def _every_hop_is_readable(run: Path) -> None:
    """<topic>/fields beside each packet channel of the UAV and the Cloud, one per packet,
    decoded by kind."""
    kinds = {"/uav/tx/sensors": {"SensorPacket"}, "/cloud/tx/control": {"ControlPacket"},
             "/uav/tx/ack": {"AckPacket"}, "/uav/rx/control": {"ControlPacket", "RelayNotice"},
             "/cloud/rx/sensors": {"SensorPacket", "RelayNotice"}}   # + lockstep notices
    for f in ("uav", "cloud", "relay"):   # the relay's copies: the endpoints' packets again
        with (run / f"{f}.mcap").open("rb") as fh:
            summary = make_reader(fh).get_summary()
        topics = {ch.topic: ch for ch in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
        raw = [t for t, ch in topics.items() if ch.message_encoding == "msgpack"]
        assert raw
        for t in raw:
            if f == "relay":
                assert t + "/fields" not in topics
                continue
            fields = topics[t + "/fields"]
            assert fields.message_encoding == "json"
            assert counts[fields.id] == counts[topics[t].id], t
        decoded = _json(run / f"{f}.mcap")
        for t, kind in kinds.items():
            for m in decoded.get(t + "/fields", []):
                assert m["kind"] in kind and m["uav_id"] == "uav1" and m["tick"] >= 0, (t, m)
                if m["kind"] == "ControlPacket":
                    assert len(m["u"][0]) == 4 and len(m["seq_t_ns"]) == len(m["u"])
                if m["kind"] == "SensorPacket":
                    assert m["signed"] and "h_m" in m["y"]


def _field(msg: dict, dotted: str) -> float | None:
    v: object = msg
    for part in dotted.split("."):
        if not isinstance(v, dict) or part not in v:
            return None
        v = v[part]
    return float(v) if isinstance(v, int | float) else None


def test_a_bad_live_view_endpoint_is_one_line():
    with pytest.raises(Exception, match="--live-view"):
        parse_endpoint("localhost:notaport")
    assert parse_endpoint("8765") == ("127.0.0.1", 8765)
    assert parse_endpoint("0.0.0.0:9000") == ("0.0.0.0", 9000)
