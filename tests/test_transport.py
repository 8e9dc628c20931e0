"""The Zenoh edge's own logic: bounded session close, a stop that wakes a waiting node."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from cloudwing.common import transport
from tests.distributed import fifo_permitted


class _Session:
    def __init__(self, block_s: float, fail: bool = False) -> None:
        self.block_s, self.fail, self.closed = block_s, fail, threading.Event()

    def close(self) -> None:
        time.sleep(self.block_s)
        if self.fail:
            raise RuntimeError("close operation timed out")
        self.closed.set()


def test_a_stuck_close_is_abandoned_and_remembered(monkeypatch, capsys):
    monkeypatch.setattr(transport, "CLOSE_TIMEOUT_S", 0.2)
    monkeypatch.setattr(transport, "SESSIONS_LEFT_OPEN", [])
    s = _Session(block_s=3.0)
    transport._close_bounded("relay", s)
    assert not s.closed.is_set()                # returned while the close was still going
    assert transport.SESSIONS_LEFT_OPEN == ["relay"]
    assert "did not close" in capsys.readouterr().err


def test_a_failing_close_is_reported_and_a_quick_one_is_silent(monkeypatch, capsys):
    monkeypatch.setattr(transport, "SESSIONS_LEFT_OPEN", [])
    transport._close_bounded("uav", _Session(block_s=0.0, fail=True))
    assert "close operation timed out" in capsys.readouterr().err
    s = _Session(block_s=0.0)
    transport._close_bounded("cloud", s)
    assert s.closed.is_set() and capsys.readouterr().err == ""
    assert transport.SESSIONS_LEFT_OPEN == []


_GET_LOOP = """
import os, random, signal, sys, threading, time
from cloudwing.common.transport import StopFlag, ZenohNode, ZenohOptions
stop = StopFlag().install()
node = ZenohNode("probe", "uav1", ZenohOptions(mode="peer")).open()
signal.signal(signal.SIGUSR2, lambda *a: None)     # a signal that only interrupts waits
def kick():
    while True:
        time.sleep(random.uniform(0.0, 0.005))
        os.kill(os.getpid(), signal.SIGUSR2)
threading.Thread(target=kick, daemon=True).start()
print("ready", flush=True)
while not stop.set:
    node.get(0.005)
print("stopped", flush=True)
os._exit(0)
"""


@pytest.mark.zenoh
@pytest.mark.slow
def test_a_node_blocked_in_get_stops_on_sigint_while_signals_interrupt_its_waits():
    """CPython 3.11's SimpleQueue.get(timeout), interrupted by a signal at the end of its
    timeout, waits forever; a stop must wake it (StopFlag.trip), or SIGINT is ignored."""
    proc = subprocess.Popen([sys.executable, "-c", _GET_LOOP], stdout=subprocess.PIPE,
                            text=True, cwd=Path(__file__).parents[1])
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(5.0)                      # thousands of interrupted waits
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
        assert "stopped" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_flood_on_one_uav_of_a_fleet_process_cannot_crowd_out_the_others():
    node = transport.ZenohNode("cloud", "uav1", transport.ZenohOptions())

    def arrive(uav: str) -> bool:
        return node.post(transport.Arrival((uav, "sensor"), 0, 0, b""), capped=True)
    assert all(arrive("uav1") for _ in range(transport.PER_UAV_INBOX))
    assert not arrive("uav1")                          # uav1's share is full ...
    assert arrive("uav2")                              # ... the others' is not
    assert node.post(transport.Arrival(("uav1", "alive"), 0, 0, ("cloud", True)))  # events go in
    got = node.get(0.0)
    assert got is not None and got.tag == ("uav1", "sensor")
    assert not arrive("uav1")                          # the event holds the freed slot
    node.get(0.0)
    assert arrive("uav1")


def test_the_inbox_is_bounded_in_bytes_as_well_as_in_arrivals():
    node = transport.ZenohNode("relay", "uav1", transport.ZenohOptions())
    big = b"\0" * (1 << 20)
    n = transport.MAX_INBOX_BYTES // len(big)
    assert all(node.post(transport.Arrival("trunk:cloud", 0, 0, big), capped=True)
               for _ in range(n))
    assert not node.post(transport.Arrival("trunk:cloud", 0, 0, b"x"), capped=True)
    assert node.drops()["inbox_full"] == {"trunk:cloud": 1}
    assert node.post(transport.Arrival("alive", 0, 0, ("cloud", True)))   # events go in
    assert node.get(0.0).data is big                    # reading frees its bytes ...
    assert node.post(transport.Arrival("trunk:cloud", 0, 0, big), capped=True)  # ... for one
    assert not node.post(transport.Arrival("trunk:cloud", 0, 0, b"x"), capped=True)


@pytest.mark.zenoh
def test_a_query_larger_than_a_packet_is_refused_before_it_is_queued():
    """Two real Zenoh sessions on loopback: a request over MAX_PACKET_BYTES is dropped
    (no reply, counted in inbox_too_large); one of a few bytes is queued with its size."""
    from cloudwing.common.packets import MAX_PACKET_BYTES
    from cloudwing.deploy.launch.stack import free_port

    port = free_port()
    key = "cloudwing/uav1/test/query"
    srv = transport.ZenohNode("cloud", "uav1", transport.ZenohOptions(
        mode="router", listen=(f"tcp/127.0.0.1:{port}",))).open()
    cli = transport.ZenohNode("operator", "uav1", transport.ZenohOptions(
        connect=(f"tcp/127.0.0.1:{port}",))).open()
    try:
        srv.queryable(key, ("uav1", "control_query"))
        time.sleep(0.5)                          # the route to the queryable
        cli.ask(key, b"x" * (MAX_PACKET_BYTES + 1), "big", 5.0)
        end = time.monotonic() + 10
        while True:                               # the big one ends with no reply
            item = cli.get(0.1)
            if item is not None:
                assert item.tag == "big" and item.data is None, item
                break
            assert time.monotonic() < end
        assert srv.get(0.0) is None
        assert srv.drops()["inbox_too_large"] == {"uav1/control_query": 1}
        cli.ask(key, b"ok", "small", 5.0)
        while srv.inbox.qsize() == 0:
            assert time.monotonic() < end
            time.sleep(0.01)
        assert srv._bytes == 2                    # queued with its payload's size ...
        item = srv.get(0.0)
        assert item is not None and item.tag == ("uav1", "control_query") and item.size == 2
        assert srv._bytes == 0 and srv.drops()["inbox_full"] == {}     # ... freed when read
        item.data.drop()
    finally:
        cli.close()
        srv.close()


def test_sessions_reach_local_peers_over_their_links_not_shared_memory(tmp_path):
    """Zenoh's shared-memory path (payloads over 3 KB to a same-host peer) cost every
    link 10-25 ms at its first such message; cloudwing's sessions, its templates and the
    configs ``cloudwing keys`` writes turn it off, and a user's own config file decides."""
    import zenoh

    from cloudwing.deploy.cli.main import main

    shm = "transport/shared_memory/enabled"
    for o in (transport.ZenohOptions(mode="client"), transport.ZenohOptions(mode="router")):
        assert o.config().get_json(shm) == "false"
    own = tmp_path / "own.json5"
    own.write_text('{ mode: "client", transport: { shared_memory: { enabled: true } } }')
    assert transport.ZenohOptions(mode="client",
                                  config_file=str(own)).config().get_json(shm) == "true"
    root = Path(__file__).resolve().parents[1] / "deploy" / "launch" / "zenoh"
    assert main(["keys", "--out", str(tmp_path / "k")]) == 0
    made = sorted((tmp_path / "k" / "zenoh").glob("*.json5"))
    assert made
    for f in [*root.glob("*.json5"), *made]:
        conf = zenoh.Config.from_file(str(f))
        assert conf.get_json(shm) == "false", f


def test_a_settled_heap_leaves_later_collections_only_what_came_after():
    """common/heap.py: what a node built before its flight is frozen, so a full
    collection in flight walks only the flight's own objects."""
    code = ("import gc; from cloudwing.common.heap import settle_heap; "
            "junk = [[i] for i in range(50000)]; settle_heap(); "
            "print(gc.get_freeze_count() >= 50000, len(gc.get_objects()) < 50000)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.split()
    assert out == ["True", "True"], out


def test_an_rt_priority_out_of_range_is_refused_and_a_refusal_is_said():
    assert "1..99" in transport.set_rt_priority(0)
    assert "1..99" in transport.set_rt_priority(100)
    out = subprocess.run([sys.executable, "-m", "cloudwing.deploy.cli.main", "relay",
                          "--rt-priority", "100", "--insecure"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert "'--rt-priority' must be in 0..99" in out.stderr, out.stderr


@pytest.mark.zenoh
@pytest.mark.skipif(not fifo_permitted(), reason="SCHED_FIFO not permitted here")
def test_rt_priority_puts_the_node_and_zenohs_threads_in_sched_fifo():
    """--rt-priority (issue #13) is set before the session opens, so Zenoh's own threads
    (rx, tx, ...) inherit it: a woken packet path takes a core at once.  A thread started
    before the session (stop-on-EOF's) keeps the normal class."""
    code = """
import os, threading
from cloudwing.common.transport import ZenohNode, ZenohOptions
before = threading.Thread(target=threading.Event().wait, daemon=True); before.start()
earlier = set(os.listdir("/proc/self/task"))
node = ZenohNode("t", "uav1", ZenohOptions(mode="peer", rt_priority=7)).open()
main, zenoh_threads = None, {}
for tid in os.listdir("/proc/self/task"):
    name = open(f"/proc/self/task/{tid}/comm").read().strip()
    policy = os.sched_getscheduler(int(tid))
    if int(tid) == os.getpid():
        main = policy
    elif int(tid) == before.native_id:
        print("before", policy == os.SCHED_OTHER)
    elif tid not in earlier:
        zenoh_threads[name] = policy == os.SCHED_FIFO
print(node.scheduling, os.sched_getparam(0).sched_priority, main == os.SCHED_FIFO)
print(len(zenoh_threads), all(zenoh_threads.values()), sorted(zenoh_threads))
node.close()
os._exit(0)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == "before True", lines          # the thread started before the session
    assert lines[1] == "fifo 7 7 True", lines        # the node's own thread
    n, all_fifo, names = lines[2].split(" ", 2)
    assert int(n) >= 2 and all_fifo == "True", lines  # Zenoh's runtime threads


def test_a_refused_rt_priority_is_said_and_the_node_flies_normally(monkeypatch, capsys):
    """Where the kernel refuses SCHED_FIFO (no root, no CAP_SYS_NICE) the node says so and
    goes on in the normal class; its summary names what it got."""
    def refuse(*_a: object) -> None:
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(transport.os, "sched_setscheduler", refuse)
    assert "not permitted" in transport.set_rt_priority(10)
    node = transport.ZenohNode("t", "uav1", transport.ZenohOptions(mode="peer", rt_priority=10))
    monkeypatch.setattr(transport.zenoh, "open", lambda conf: object())
    node.open()
    assert node.scheduling.startswith("normal (--rt-priority 10: not permitted"), node.scheduling
    assert "[t] --rt-priority 10: not permitted" in capsys.readouterr().err
    transport._OPEN_INBOXES.remove(node.inbox)


def test_the_launchers_refuse_a_bad_rt_priority_before_starting_anything(tmp_path):
    for cmd in (["demo", "--out", str(tmp_path / "d")],
                ["fleet", "--uavs", "2", "--out", str(tmp_path / "f")]):
        out = subprocess.run([sys.executable, "-m", "cloudwing.deploy.cli.main", *cmd,
                              "--rt-priority", "100"], capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
        assert "'--rt-priority' must be in 0..99" in out.stderr, out.stderr
        assert not (tmp_path / cmd[-1].rsplit("/", 1)[-1]).exists()
