"""Issue #5: MCAP on every hop, read back by the mcap library; replay; report."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from cloudwing.common.channels import RAW, SIGNALS
from cloudwing.common.packets import SensorPacket, parse
from cloudwing.common.recorder import (
    UNFINISHED_META,
    Recorder,
    channel_schemas,
    iter_file,
    read_metadata,
)
from cloudwing.common.transport import ZenohNode, ZenohOptions, rx_key
from cloudwing.deploy.launch.stack import free_port, spawn, start_stack, wait_port
from tests.distributed import cloudwing, collect, explain, fly_distributed, wait_for_log

ARGV = ["--profile", "bernoulli30", "--seed", "6", "--duration-s", "5"]


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    res = fly_distributed(ARGV, "lockstep", d)
    assert res["rc"] == 0, explain(res)
    return d


@pytest.fixture(scope="module")
def sim_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("sim") / "flight.mcap"
    out = cloudwing("sim", "--profile", "bernoulli30", "--seed", "6", "--duration-s", "30",
                    "--mcap", str(p), "--json")
    assert out.returncode == 0, out.stderr
    return p


def messages(path: Path) -> dict[str, list[bytes]]:
    """Read with the mcap library's own reader, through its index."""
    out: dict[str, list[bytes]] = {}
    with path.open("rb") as fh:
        reader = make_reader(fh)
        assert reader.get_summary() is not None, f"{path} has no summary"
        for _schema, channel, msg in reader.iter_messages():
            out.setdefault(channel.topic, []).append(msg.data)
    return out


@pytest.mark.zenoh
@pytest.mark.slow
def test_every_hop_is_recorded_and_nothing_is_lost(lockstep_run):
    uav, cloud, relay = (messages(lockstep_run / f"{n}.mcap") for n in ("uav", "cloud", "relay"))
    decisions = [json.loads(d) for d in relay["/relay/decisions"]]
    s = [d["outcome"] for d in decisions if d["channel"] == "sensor"]
    sent = len(uav["/uav/tx/sensors"])
    assert sent == 250
    assert sent == s.count("delivered") + s.count("dropped")
    received = [parse(b)[0] for b in cloud["/cloud/rx/sensors"]]
    n_packets = sum(isinstance(m, SensorPacket) for m in received)
    assert n_packets == s.count("delivered")
    assert len(relay["/relay/in/sensor"]) == sent
    c = [d["outcome"] for d in decisions if d["channel"] == "control"]
    assert len(cloud["/cloud/tx/control"]) == c.count("delivered") + c.count("dropped")
    # what the relay put out is what its receivers recorded as come, to the last tick (the
    # Cloud and the UAV hold their arrivals' records until they have answered: #13)
    for ch, rx in (("sensor", cloud["/cloud/rx/sensors"]), ("ack", cloud["/cloud/rx/ack"]),
                   ("control", uav["/uav/rx/control"])):
        assert rx == relay[f"/relay/out/{ch}"], ch
    for topic, (owner, _, _) in RAW.items():
        rec = {"uav": uav, "cloud": cloud, "relay": relay}[owner]
        assert topic in rec, f"{topic} missing from {owner}.mcap"
    for topic, (owner, _) in SIGNALS.items():
        if topic not in ("/relay/profile", "/cloud/reconfig"):   # only when asked for
            assert topic in {"uav": uav, "cloud": cloud, "relay": relay}[owner], topic
    assert json.loads((lockstep_run / "scenario.json").read_text())["name"] == "paper"
    assert json.loads((lockstep_run / "profile.json").read_text())["name"] == "bernoulli30"
    for n in ("uav", "cloud", "relay"):    # every node ended its recording: none unfinished
        assert UNFINISHED_META not in read_metadata(lockstep_run / f"{n}.mcap"), n


@pytest.mark.zenoh
@pytest.mark.slow
def test_json_channels_validate_against_their_own_schemas(lockstep_run, sim_file):
    for f in [*(lockstep_run / f"{n}.mcap" for n in ("uav", "cloud", "relay")), sim_file]:
        schemas = channel_schemas(f)
        assert schemas
        for s in schemas.values():
            jsonschema.Draft202012Validator.check_schema(s)
        validators = {t: jsonschema.Draft202012Validator(s) for t, s in schemas.items()}
        n = 0
        for topic, enc, _, data, _ in iter_file(f):
            if enc == "json":
                validators[topic].validate(json.loads(data))
                n += 1
        assert n > 0


def foxglove_refuses(schema: dict, where: str = "") -> list[str]:
    """What Foxglove's JSON Schema reader (``parseJsonSchema`` of Foxglove Studio and of
    its fork Lichtblick, packages/mcap-support) would refuse in ``schema``: it throws for
    the whole channel, so none of its fields reaches a panel.  It reads an object's
    properties, each of one type (boolean, string, number, integer, object, or an array of
    boolean, string, number, integer or object items) or a oneOf of numeric consts."""
    if schema.get("type") != "object":
        return [f"{where or 'root'}: not an object"]
    out = []
    for name, f in (schema.get("properties") or {}).items():
        at = f"{where}.{name}".lstrip(".")
        if "oneOf" in f:
            if not all(isinstance(a.get("const"), int | float) for a in f["oneOf"]):
                out.append(f"{at}: oneOf of non-numbers")
            continue
        t = f.get("type")
        if t == "object":
            out += foxglove_refuses(f, at)
        elif t == "array":
            item = f.get("items") or {}
            if item.get("type") == "object":
                out += foxglove_refuses(item, at + "[]")
            elif item.get("type") not in ("boolean", "string", "number", "integer"):
                out.append(f"{at}: array of {item.get('type')!r}")
        elif t == "string":
            if f.get("contentEncoding") not in (None, "base64"):
                out.append(f"{at}: contentEncoding {f['contentEncoding']!r}")
        elif t not in ("boolean", "number", "integer"):
            out.append(f"{at}: type {t!r}")
    return out


def test_the_foxglove_check_refuses_what_foxglove_refuses():
    ok = {"type": "object", "properties": {
        "a": {"type": "number"}, "b": {"type": "array", "items": {"type": "object",
                                                                   "properties": {}}},
        "c": {"oneOf": [{"const": 1}, {"const": 2}]}, "d": {"type": "string",
                                                          "contentEncoding": "base64"}}}
    assert foxglove_refuses(ok) == []
    for bad in ({"type": ["number", "null"]}, {"type": "null"},
                {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
                {"oneOf": [{"type": "number"}, {"type": "null"}]}, {"anyOf": []},
                {"type": "object", "properties": {"x": {"type": ["integer", "null"]}}}):
        assert foxglove_refuses({"type": "object", "properties": {"f": bad}}), bad


@pytest.mark.zenoh
@pytest.mark.slow
def test_every_json_channel_is_one_foxglove_can_read(lockstep_run, sim_file):
    """Found by opening a demo's recording in Lichtblick 1.28 (headless Chromium): five
    channels with nullable numbers, and /cloud/mpc's rows as arrays, were refused whole,
    and the layout's four plots stayed empty."""
    for f in [*(lockstep_run / f"{n}.mcap" for n in ("uav", "cloud", "relay")), sim_file]:
        schemas = channel_schemas(f)
        assert schemas
        problems = {t: p for t, s in schemas.items() if (p := foxglove_refuses(s))}
        assert problems == {}, f


@pytest.mark.zenoh
@pytest.mark.slow
def test_report_of_a_lockstep_run_equals_sim(lockstep_run):
    rep = cloudwing("report", str(lockstep_run), "--json", "--no-plots")
    assert rep.returncode == 0, rep.stderr
    r = json.loads(rep.stdout)
    sim = json.loads(cloudwing("sim", *ARGV, "--json").stdout)
    for k in ("rmse_altitude_m", "max_abs_altitude_error_m", "stable", "sensor_drop_rate",
              "actuator_drop_rate", "max_consecutive_drops_sensor",
              "max_consecutive_drops_actuator", "ticks", "planned_ticks"):
        assert r[k] == sim[k], (k, r[k], sim[k])


@pytest.mark.zenoh
@pytest.mark.slow
def test_report_writes_the_plots(lockstep_run, tmp_path):
    rep = cloudwing("report", str(lockstep_run), "--out", str(tmp_path))
    assert rep.returncode == 0, rep.stderr
    for name in ("altitude", "pitch", "elevator", "drops", "buffer"):
        p = tmp_path / f"{name}.png"
        assert p.stat().st_size > 5000 and p.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.zenoh
@pytest.mark.slow
def test_rerun_cloud_is_identical_then_reports_a_weight_change(lockstep_run, sim_file):
    for target in (lockstep_run, sim_file):
        same = cloudwing("replay", "--rerun-cloud", str(target), "--json")
        assert same.returncode == 0, same.stderr
        res = json.loads(same.stdout)
        assert res["identical"] and res["max_abs_diff"] == 0.0 and res["ticks"] > 200
    changed = cloudwing("replay", "--rerun-cloud", str(sim_file), "--set", "mpc.qy_theta=0.2",
                        "--json")
    assert changed.returncode == 1
    res = json.loads(changed.stdout)
    assert not res["identical"] and res["first_differing_tick"] >= 500   # the doublet at 10 s
    assert res["differences"][0]["tick"] == res["first_differing_tick"]


@pytest.mark.zenoh
@pytest.mark.slow
def test_replay_republishes_with_the_original_keys(sim_file, tmp_path):
    port = free_port()
    # a lockstep relay blocks rather than drops under congestion (a busy machine must not
    # lose a packet here); a real-time one would count it lost, as it should in flight
    # the sim's recording holds unsigned packets of flight 0 (nothing crossed a network)
    relay = spawn("relay", ["--loss-rate", "0", "--timing", "lockstep", "--listen",
                            f"tcp/127.0.0.1:{port}", "--no-record", "--insecure"], tmp_path)
    sub = None
    try:
        wait_port("127.0.0.1", port)
        sub = ZenohNode("test", "uav1", ZenohOptions(
            connect=(f"tcp/127.0.0.1:{port}",))).open()
        sub.subscribe(rx_key("uav1", "sensor"), "s")
        time.sleep(0.5)
        out = cloudwing("replay", str(sim_file), "--topics", "/uav/tx/sensors", "--speed",
                        "20", "--connect", f"tcp/127.0.0.1:{port}", "--insecure", timeout=120)
        assert out.returncode == 0, out.stderr
        got = []
        while len(got) < 1500 and (item := sub.get(5.0)) is not None:
            got.append(parse(item.data)[0].tick)
    finally:
        if sub is not None:
            sub.close()
        relay.stop()
    assert got == list(range(1500)), f"{len(got)} packets"


@pytest.mark.zenoh
@pytest.mark.slow
def test_sigkill_leaves_a_readable_file(tmp_path):
    port = free_port()
    st = start_stack(["--loss-rate", "0", "--duration-s", "30"], "realtime", port, tmp_path)
    try:
        assert st.uav is not None
        wait_for_log(st.uav, "t =   5.0 s")          # 250 ticks flown
        st.uav.proc.kill()
        st.uav.proc.wait(5)
    finally:
        st.stop()
    res = collect(st, -9, tmp_path / "none.npz")
    ticks = [json.loads(d)["tick"] for t, enc, _, d, _ in iter_file(tmp_path / "uav.mcap")
             if t == "/uav/truth"]
    assert ticks == list(range(len(ticks))), "messages up to the last chunk, in order"
    # the recorder closes a chunk at least every second: at most ~2 s can be missing
    assert len(ticks) >= 150, (len(ticks), explain(res))
    # it really died of the SIGKILL, mid-flight: no clean exit wrote the 30 s of the flight
    assert st.uav.proc.returncode == -9, st.uav.proc.returncode
    assert len(ticks) < 1500, len(ticks)
    assert "recording to" in res["uav_log"]
    rep = cloudwing("report", str(tmp_path / "uav.mcap"), "--json", "--no-plots")
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout)["ticks"] == len(ticks)
    # the writer saw the node die (no end frame) and says so in the file and the report
    assert "killed" in read_metadata(tmp_path / "uav.mcap")[UNFINISHED_META]["reason"]
    assert json.loads(rep.stdout)["unfinished_files"] == ["uav.mcap"]
    assert "uav.mcap is unfinished" in rep.stderr, rep.stderr
    assert UNFINISHED_META not in read_metadata(tmp_path / "cloud.mcap")   # it was stopped


def _readable(path: Path, why: list[str]) -> int:
    """Messages a reader gets from a file still being written (0 while its head is not;
    the reader's complaint then goes to ``why``, for the test's message)."""
    try:
        return sum(1 for _ in iter_file(path))
    except Exception as exc:        # a chunk still being written: not readable yet
        why[:] = [repr(exc)]
        return 0


@pytest.mark.slow    # a real writer process, 2 s of writing, then waiting for its chunk
def test_a_killed_writer_leaves_a_file_readable_to_its_last_chunk(tmp_path):
    """SIGKILL the writer process itself: no footer, no summary, still readable."""
    import os
    import signal

    from cloudwing.common.recorder import Recorder

    rec = Recorder(tmp_path / "k.mcap", "t", flush_every_s=0.2, announce=False)
    rec.signal("/x", {"type": "object"})
    k = 0
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        rec.write("/x", k, {"tick": k})
        k += 1
        time.sleep(0.001)
    rec._flush(block=True)
    # the writer closes its chunk by itself (flush_every_s + NAP_S after its last close,
    # once it gets the CPU: it runs SCHED_IDLE, and on a CI machine busy with other tests
    # a fixed 1 s wait once saw 1105 of 1588 messages): kill it once the file holds all
    end, why = time.monotonic() + 60, []
    while _readable(tmp_path / "k.mcap", why) < k:
        assert time.monotonic() < end, f"the writer never closed its chunk by itself {why}"
        time.sleep(0.1)
    os.kill(rec._proc.pid, signal.SIGKILL)
    rec._proc.wait(5)
    rec.close()
    got = [json.loads(d)["tick"] for _, _, _, d, _ in iter_file(tmp_path / "k.mcap")]
    from cloudwing.common.recorder import finished

    assert not finished(tmp_path / "k.mcap")            # really cut short: no summary
    assert got == list(range(k)), (len(got), k)
    # `cloudwing recover` makes the finished file, in place, with the same messages; a
    # file of the run it cannot recover is said, and the others are still recovered
    (tmp_path / "empty.mcap").write_bytes(b"")
    rec = cloudwing("recover", str(tmp_path))
    assert rec.returncode == 1 and "k.mcap: recovered" in rec.stderr, rec.stderr
    assert "empty.mcap: empty file" in rec.stderr and "Traceback" not in rec.stderr
    assert finished(tmp_path / "k.mcap")
    assert [json.loads(d)["tick"] for _, _, _, d, _ in iter_file(tmp_path / "k.mcap")] == got
    again = cloudwing("recover", str(tmp_path / "k.mcap"))
    assert again.returncode != 0 and "already a finished recording" in again.stderr
    assert "Traceback" not in again.stderr


@pytest.mark.parametrize("what", ["empty", "not_mcap", "truncated"])
@pytest.mark.parametrize("cmd", ["report", "replay"])
def test_bad_files_give_a_one_line_error(tmp_path, sim_file, what, cmd):
    p = tmp_path / "bad.mcap"
    if what == "empty":
        p.write_bytes(b"")
    elif what == "not_mcap":
        p.write_text("hello, this is not a recording\n")
    else:
        p.write_bytes(sim_file.read_bytes()[:300])
    args = [cmd, str(p)] + (["--rerun-cloud"] if cmd == "replay" else [])
    out = cloudwing(*args)
    assert out.returncode != 0
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_missing_target_is_an_error():
    out = cloudwing("report", "/nonexistent/run", timeout=60)
    assert out.returncode == 2 and "no such file" in out.stderr


def test_a_failing_pipe_write_is_counted_not_raised(tmp_path):
    """Recorder.write never raises in the node's loop: an OSError other than a closed
    pipe (here EBADF, a descriptor the pipe's write cannot use) is the recording's
    error, and what follows is counted, as after a writer that died."""
    import os

    from cloudwing.common.recorder import Recorder

    rec = Recorder(tmp_path / "e.mcap", "t", announce=False)
    rec.signal("/x", {"type": "object"})
    pipe, rec._w = rec._w, os.open(os.devnull, os.O_RDONLY)   # writes fail with EBADF
    try:
        rec.write("/x", 0, {"tick": 0})
        rec._flush(block=False)
        rec.write("/x", 1, {"tick": 1})
    finally:
        os.close(rec._w)
        rec._w = pipe
    assert rec.error and "could not write" in rec.error and rec.lost == 1, (rec.error, rec.lost)
    rec.close()


def test_a_lossless_recorder_waits_and_a_lossy_one_names_its_drops(tmp_path):
    """A newcomer's check: `sim --duration-s 300 --mcap` dropped a third of its messages
    (the in-process flight outruns the writer), and report then judged the flight by
    the gap.  A lossless recorder (sim, lockstep nodes) waits for its writer instead, but
    at most lossless_wait_s (a writer stopped for longer makes it drop); a real-time one
    drops at once; a file with drops says how many (metadata recorder_dropped).

    The waits are the test's, not LOSSLESS_WAIT_S: a writer that was stopped for 0.25 s
    is given 30 s to catch up (on a loaded CI machine 8 MB took it more than the default
    1 s once), and one stopped for 3 s is given 0.5 s, so neither outcome rests on the
    machine's speed."""
    import os
    import signal
    import threading

    from cloudwing.common.recorder import DROPPED_META, MAX_PENDING, Recorder, read_metadata

    blob = {"pad": "x" * 4000}
    n = 2 * MAX_PENDING // 4000                 # twice what may wait for the writer
    for i, (lossless, stop_s, wait_s) in enumerate(((True, 0.25, 30.0), (False, 1.0, 30.0),
                                                    (True, 3.0, 0.5))):
        path = tmp_path / f"{i}.mcap"
        rec = Recorder(path, "t", announce=False, lossless=lossless, lossless_wait_s=wait_s)
        rec.signal("/x", {"type": "object"})
        os.kill(rec._proc.pid, signal.SIGSTOP)  # a writer that cannot keep up at all
        wake = threading.Timer(stop_s, os.kill, (rec._proc.pid, signal.SIGCONT))
        wake.start()                            # ... for a while
        try:
            for k in range(n):
                rec.write("/x", k, {"tick": k, **blob})
        finally:
            wake.cancel()
            os.kill(rec._proc.pid, signal.SIGCONT)
        rec.close()
        got = sum(1 for _ in iter_file(path))
        meta = read_metadata(path)
        if i == 0:
            assert rec.dropped == 0 and got == n and DROPPED_META not in meta
        else:
            assert rec.dropped > 0 and got == n - rec.dropped and rec.gave_up == (i == 2)
            assert meta[DROPPED_META] == {"messages": str(rec.dropped)}


def test_recorder_writes_every_message_numpy_and_nan_included(tmp_path):
    from cloudwing.common.recorder import Recorder

    rec = Recorder(tmp_path / "x.mcap", "t", announce=False)
    rec.signal("/x", {"type": "object"})
    for k in range(20000):
        rec.write("/x", k, {"tick": k, "v": np.float64(k) / 3, "nan": float("nan")})
    rec.close()
    assert rec.written == 20000 and rec.error is None
    assert sum(1 for _ in iter_file(tmp_path / "x.mcap")) == 20000


def test_held_records_are_bounded_and_handed_in_order(tmp_path):
    """A node holds its arrivals' records until it has answered (``hold``, ``hand``): a
    flood of arrivals is handed every HOLD_MAX, and what is held at the end is recorded."""
    from cloudwing.common.recorder import HOLD_MAX

    rec = Recorder(tmp_path / "x.mcap", "t", announce=False)
    rec.raw("/rx", fields=False)
    rec.signal("/x", {"type": "object"})
    most = 0
    for k in range(10 * HOLD_MAX + 3):
        rec.hold("/rx", k, bytes([k % 256]) * 8)
        most = max(most, len(rec.held))
        if k == 5:
            rec.hand()
            assert not rec.held
            rec.write("/x", k, {"tick": k})
    rec.close()
    assert most == HOLD_MAX - 1 and rec.error is None
    got = [(topic, t) for topic, _, t, _, _ in iter_file(tmp_path / "x.mcap")]
    n = 10 * HOLD_MAX + 3
    assert sorted(got, key=lambda r: r[1]) == sorted([("/rx", k) for k in range(n)]
                                                     + [("/x", 5)], key=lambda r: r[1])
    assert got.index(("/x", 5)) == 6      # after the six handed, before the rest


def test_the_writer_naps_only_while_its_pipe_is_not_full():
    """The writer naps after a read so the pipe gathers (fewer wake-ups), but not after a
    read as large as the pipe: it then reads again at once, so a fleet's rate (a 50-UAV
    Cloud in real time writes about 7 MB/s) cannot pile up past MAX_PENDING while it
    sleeps.  Whether a given machine keeps up at a given rate is a measurement, not a
    test: `python -m bench.bench_recording --writer-rates 4 8 12 16`."""
    from cloudwing.common.recorder import NAP_S, nap_after

    pipe = 1 << 20
    assert nap_after(pipe, pipe) == 0.0 and nap_after(pipe + 1, pipe) == 0.0
    assert nap_after(pipe - 1, pipe) == NAP_S > 0 and nap_after(1, pipe) == NAP_S
    # NAP_S of the pipe's bytes arriving from a 12 MB/s node would be 3 MB: more than the
    # pipe holds, so at that rate every read fills it and the writer never naps
    assert 12e6 * NAP_S > pipe


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="Linux scheduling classes")
def test_the_writer_yields_while_flying_and_finishes_at_a_normal_share(tmp_path):
    from cloudwing.common.recorder import Recorder

    rec = Recorder(tmp_path / "x.mcap", "t", announce=False)
    rec.signal("/x", {"type": "object"})
    deadline = time.monotonic() + 30
    while os.sched_getscheduler(rec._proc.pid) != os.SCHED_IDLE:   # set as it starts
        assert time.monotonic() < deadline, "the writer never went SCHED_IDLE"
        time.sleep(0.05)
    rec.end_input()
    try:
        assert os.sched_getscheduler(rec._proc.pid) == os.SCHED_OTHER
    except ProcessLookupError:        # already finished: nothing left to starve
        pass
    rec.close()
    assert rec.error is None and rec._proc.returncode == 0


def test_channel_docs_are_generated_from_the_code():
    from cloudwing.common.channels import markdown

    doc = Path(__file__).resolve().parents[1] / "docs" / "channels.md"
    assert doc.read_text().strip() == markdown().strip(), \
        "run: python -m cloudwing.common.channels > docs/channels.md"


@pytest.mark.parametrize("live", [False, True])
def test_a_node_that_ends_leaves_a_finished_recording_one_that_dies_does_not(tmp_path, live):
    """_fly ends every recorder (with --live-view it is a Tee of recorder and live view):
    its file carries no recorder_unfinished; a pipe closed without the end frame does."""
    import argparse

    from cloudwing.common.live import LiveView, Tee
    from cloudwing.common.recorder import Recorder
    from cloudwing.deploy.cli.nodes import _fly

    def recorder(name: str):   # noqa: ANN202
        rec = Recorder(tmp_path / f"{name}.mcap", "uav", announce=False)
        rec.signal("/x", {"type": "object"})
        rec.write("/x", 0, {"tick": 0})
        return Tee(rec, LiveView(f"127.0.0.1:{free_port()}", "uav")) if live else rec

    args = argparse.Namespace(summary=None)
    assert _fly(args, recorder("ended"), lambda: {"ok": True}) == 0
    assert UNFINISHED_META not in read_metadata(tmp_path / "ended.mcap")
    died = recorder("died")
    rec = died.rec if live else died
    rec._flush(block=True)
    os.close(rec._w)                      # as a SIGKILL of the node would: no end frame
    rec._w = -1
    assert rec._proc.wait(30) == 0
    if live:
        died.live.close()
    assert UNFINISHED_META in read_metadata(tmp_path / "died.mcap")


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_both_chunk_compressions_read_back_whole(tmp_path, compression):
    """LZ4 is the default (cheaper for a flight's writers), zstd on request: the mcap
    library reads every message of either, and its chunks say which."""
    path = tmp_path / f"{compression}.mcap"
    rec = Recorder(path, "t", announce=False, compression=compression)
    rec.raw("/t/raw", fields=False)
    for k in range(2000):
        rec.write("/t/raw", k, bytes([k % 256]) * 40)
    rec.close()
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        got = [m.data for _, _, m in reader.iter_messages()]
        chunks = reader.get_summary().chunk_indexes
    assert got == [bytes([k % 256]) * 40 for k in range(2000)]
    assert chunks and {c.compression for c in chunks} == {compression}


def test_an_unknown_compression_is_refused_before_a_writer_starts(tmp_path):
    with pytest.raises(ValueError, match="lz4"):
        Recorder(tmp_path / "x.mcap", "t", announce=False, compression="gzip")
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("flag,want", [([], "lz4"), (["--compression", "zstd"], "zstd")])
def test_the_command_line_picks_the_recordings_compression(tmp_path, flag, want):
    """``--compression`` (sim, the nodes, demo, fleet) reaches the writer; a bad value is
    argparse's error, not a traceback."""
    path = tmp_path / "sim.mcap"
    r = cloudwing("sim",
                  "--duration-s", "1", "--mcap", str(path), "--json", *flag, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    assert chunks and {c.compression for c in chunks} == {want}
    bad = cloudwing("sim",
                    "--compression", "gzip", timeout=60)
    assert bad.returncode == 2 and "invalid choice: 'gzip'" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_compression_is_refused_where_nothing_is_recorded_and_offers_what_the_writer_has():
    """A flag that would be ignored is an error that names it; the choices are the
    writer's own (common/recorder.py COMPRESSIONS)."""
    from cloudwing.common.recorder import COMPRESSIONS
    from cloudwing.deploy.cli.main import build_parser

    for argv in (["sim", "--compression", "zstd"],
                 ["fleet", "--uavs", "2", "--no-record", "--compression", "zstd"],
                 ["relay", "--no-record", "--compression", "zstd", "--insecure"]):
        r = cloudwing(*argv, timeout=120)
        assert r.returncode == 2 and "'--compression'" in r.stderr, (argv, r.stderr[-500:])
        assert "records nothing" in r.stderr and "Traceback" not in r.stderr
    for cmd in ("sim", "uav", "cloud", "relay", "demo", "fleet"):
        args = build_parser().parse_args([cmd, "--compression", COMPRESSIONS[-1]])
        assert args.compression == COMPRESSIONS[-1]
        with pytest.raises(SystemExit):
            build_parser().parse_args([cmd, "--compression", "gzip"])
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    choices = {tuple(a.choices) for p in sub.choices.values() for a in p._actions
               if a.dest == "compression"}
    assert choices == {COMPRESSIONS}


def test_replay_reads_a_sequence_as_columns_and_as_the_rows_of_older_recordings():
    from cloudwing.common.channels import INPUTS
    from cloudwing.deploy.runs.replay import _sequence
    seq = np.arange(12.0).reshape(3, 4)
    columns = dict(zip(INPUTS, seq.T.tolist(), strict=True))
    assert np.array_equal(_sequence(columns), seq)
    assert np.array_equal(_sequence(seq.tolist()), seq)
