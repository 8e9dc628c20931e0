"""The launchers' fork server (deploy/launch/zygote.py): a forked node is a process of its
own with the launcher's settings, its exit status and signals as with subprocess.Popen,
and exec wherever a fork could not give the node what it needs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from cloudwing.deploy.launch import stack
from cloudwing.deploy.launch.zygote import SPAWN_ENV, ForkedProc, Zygote, import_env

PROBE = "tests.zygote_probe:main"
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def zygote() -> Iterator[Zygote]:
    z = Zygote()
    yield z
    z.close()
    assert z.proc.wait(10) == 0          # the launcher hung up: the server leaves


def probe(z: Zygote, tmp: Path, *args: str, stdin: int | None = None, **kw) -> ForkedProc:
    err = os.open(tmp / "stderr", os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    null = os.open(os.devnull, os.O_RDWR)
    try:
        return z.spawn([str(tmp / "out.json"), *args], {**os.environ, **kw.pop("env", {})},
                       stdin=null if stdin is None else stdin, stdout=null, stderr=err,
                       entry=PROBE, **kw)
    finally:
        os.close(err)
        os.close(null)


def test_a_forked_process_has_the_launchers_settings_and_its_own_session(zygote, tmp_path,
                                                                         monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("HOME", raising=False)            # the server has it: the child not
    rd, wr = os.pipe()
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    core = min(os.sched_getaffinity(0))
    got_proc: list[ForkedProc] = []

    def launch() -> None:       # Linux's nice is per thread: a launcher thread of its own,
        os.setpriority(os.PRIO_PROCESS, 0, nice + 2)     # which need not lower it again
        got_proc.append(probe(zygote, tmp_path, "stdin", "7", stdin=rd, cpus={core},
                              env={"CW_PROBE": "from the launcher"},
                              stdin_writer=os.fdopen(wr, "wb")))
    mask = os.umask(0o027)                                # not the server's 022
    try:
        t = threading.Thread(target=launch)
        t.start()
        t.join(60)
    finally:
        os.umask(mask)
    os.close(rd)
    p = got_proc[0]
    p.stdin.write(b"hello")
    p.stdin.close()                                       # EOF: the probe goes on
    assert p.wait(30) == 7 and p.poll() == 7 and p.returncode == 7
    got = json.loads((tmp_path / "out.json").read_text())
    assert got["pid"] == p.pid == got["sid"]              # a session of its own
    assert got["pid"] != zygote.proc.pid
    assert got["cwd"] == str(tmp_path)
    assert got["env"] == "from the launcher"
    assert got["nice"] == nice + 2
    assert got["cpus"] == [core]
    assert got["umask"] == 0o027
    assert got["env_keys"] == sorted({*os.environ, "CW_PROBE"})   # and nothing of the server's
    assert got["stdin"] == "hello"
    assert got["argv"][1:] == [str(tmp_path / "out.json"), "stdin", "7"]
    assert (tmp_path / "stderr").read_text() == "to stderr\n"


def test_signals_and_exit_status_are_popens(zygote, tmp_path):
    p = probe(zygote, tmp_path, "sleep")
    with pytest.raises(subprocess.TimeoutExpired):
        p.wait(0.3)
    assert p.poll() is None
    p.send_signal(signal.SIGTERM)
    assert p.wait(30) == -signal.SIGTERM
    p.kill()                                   # ended: nothing is signalled, nothing raised
    q = probe(zygote, tmp_path, "sleep")
    q.kill()
    assert q.wait(30) == -signal.SIGKILL


def test_what_a_fork_cannot_give_is_execed(tmp_path, monkeypatch):
    # a server of its own: this worker's may have started in an environment an earlier
    # test changed (then every node is exec'd, which is this test's subject, not its start)
    monkeypatch.setattr(stack, "_ZYGOTE", [])
    stack._zygote(dict(os.environ))
    z = stack._ZYGOTE[0]
    assert z is not None, "the fork server did not start"
    try:
        assert z.fits(dict(os.environ)), (z.env, import_env(dict(os.environ)))
        assert not z.fits({**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)})  # imports differ
        assert not z.fits({**os.environ, "PYTHONPATH": str(tmp_path)})
        assert not z.fits({**os.environ, SPAWN_ENV: "exec"})
        bad = stack.spawn("relay", ["--set", "nosuch=1"], tmp_path, name="forked")
        assert isinstance(bad.proc, ForkedProc) and bad.proc.wait(60) == 2
        assert "--set" in (tmp_path / "forked.log").read_text()
        monkeypatch.setenv(SPAWN_ENV, "exec")
        ex = stack.spawn("relay", ["--set", "nosuch=1"], tmp_path, name="execed")
        assert isinstance(ex.proc, subprocess.Popen) and ex.proc.wait(60) == 2
        assert (tmp_path / "execed.log").read_text() == (tmp_path / "forked.log").read_text()
    finally:
        z.close()
