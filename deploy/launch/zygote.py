"""A fork server for the launchers (``demo``, ``fleet``, the test stacks): nodes start in
milliseconds, not seconds.

A node started as ``python -m cloudwing.deploy.cli.main <node>`` spends 2-3 s of CPU
importing numba, SciPy and OSQP before it does anything; a flight's three nodes start at
once, and on two cores that took as long as a whole lockstep flight (``bench/``).  This
server imports the nodes' code once, then forks each node, which runs the same
``main(argv)`` with the launcher's environment, working directory, niceness and cores,
its own session and its own stdin, stdout and stderr: a real OS process, the same command
line.  The server never opens a Zenoh session, never calls a kernel (it only sets up
numba's compiler, which every node would do on its first kernel) and starts no thread
of its own (only the BLAS pool numpy starts at import, which forks safely), so a child is
a fresh process in all but the modules already imported (and what is fixed when an
interpreter starts: the hash seed, which every child of one server shares).

The launcher keeps :func:`subprocess.Popen`'s interface (:class:`ForkedProc`): the server
reports each child's exit status over the socket, and signals go through a pidfd, so a
recycled pid is never signalled.  Exec stays for what a fork cannot give: a network
namespace, an environment that changes what the imports see (``PYTHON*``, ``NUMBA_*``,
``XDG_CACHE_HOME``), and ``CLOUDWING_SPAWN=exec``.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from typing import Any

from cloudwing.common.errors import CloudwingError

SPAWN_ENV = "CLOUDWING_SPAWN"          # "exec": never fork (a user's or a benchmark's choice)
# what an import reads from the environment: a node that sees other values than the
# server did is exec'd, so it imports with its own
_IMPORT_ENV = ("PYTHON", "NUMBA_", "XDG_CACHE_HOME", "CLOUDWING_NUMBA", "OPENBLAS",
               "OMP_", "MKL_", "LD_", "TMPDIR", "LANG", "LC_", "TZ")
_MAX_MSG = 1 << 20                     # a request: argv and environment, well under this
ENTRY = "cloudwing.deploy.cli.main:main"   # what a forked node runs: the CLI
_REAP_S = 0.02                         # how often the server looks for children that ended
PRELOAD = ("cloudwing.deploy.cli.main", "cloudwing.deploy.cli.parsers",
           "cloudwing.deploy.cli.nodes", "cloudwing.deploy.cli.security",
           "cloudwing.cloud_node.node", "cloudwing.uav_node.node", "cloudwing.uav_node.fleet",
           "cloudwing.netem.relay")


def import_env(env: dict[str, str]) -> dict[str, str]:
    """The part of an environment that imports depend on."""
    return {k: v for k, v in env.items() if k.startswith(_IMPORT_ENV)}


# -- the server ---------------------------------------------------------------------------

def _send(sock: socket.socket, msg: dict[str, Any]) -> None:
    sock.sendall(json.dumps(msg).encode())


def _serve(sock: socket.socket) -> dict[str, Any] | None:
    """Fork a child per request until the launcher hangs up (None), reporting each
    child's pid and, once it has ended, its exit status.  In a child this returns its
    request, for :func:`_become` to run."""
    live: set[int] = set()
    while True:
        for pid in list(live):
            try:
                done, status = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                done, status = pid, 255 << 8
            if done:
                live.discard(pid)
                with contextlib.suppress(OSError):
                    _send(sock, {"exit": pid, "rc": os.waitstatus_to_exitcode(status)})
        if not select.select([sock], [], [], _REAP_S)[0]:
            continue
        try:
            data, fds, _, _ = socket.recv_fds(sock, _MAX_MSG, 3)
        except OSError:
            data, fds = b"", []
        if not data:
            return None                # the launcher is gone; the children fly on
        req = json.loads(data)
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            sock.close()
            req["fds"] = fds
            return req
        for fd in fds:
            os.close(fd)
        live.add(pid)
        try:                           # opened before the child can be reaped: its own
            pidfd = [os.pidfd_open(pid)]
        except OSError:                # no pidfd here: the launcher signals by pid
            pidfd = []
        try:
            socket.send_fds(sock, [json.dumps({"id": req["id"], "pid": pid}).encode()], pidfd)
        except OSError:                # the launcher is gone; the children fly on
            return None
        finally:
            for fd in pidfd:
                os.close(fd)


def _become(req: dict[str, Any]) -> int:
    """In a forked child: take the launcher's settings for this node, then run it."""
    os.setsid()
    for target, fd in zip((0, 1, 2), req["fds"], strict=True):
        os.dup2(fd, target)
    for fd in req["fds"]:
        if fd > 2:
            os.close(fd)
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    os.umask(req["umask"])
    with contextlib.suppress(OSError):
        os.sched_setaffinity(0, req["cpus"])
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, req["nice"])
    signal.signal(signal.SIGINT, signal.default_int_handler)
    name, func = req["entry"].split(":")
    mod = importlib.import_module(name)
    sys.argv = [getattr(mod, "__file__", name), *req["argv"]]
    return getattr(mod, func)(req["argv"])


def preload() -> None:
    """What every node imports and sets up before it flies: the server does it once (and
    ``deploy/bytecode.py`` once at install, for the bytecode)."""
    for mod in PRELOAD:
        importlib.import_module(mod)
    from numba.core.registry import cpu_target

    cpu_target.target_context.refresh()   # numba's own set-up: 0.75 s a process here


def _server_main(fd: int) -> int:
    sock = socket.socket(fileno=fd)
    env = import_env(dict(os.environ))      # as the launcher gave it (imports may add)
    try:
        preload()
    except Exception as exc:            # the launcher execs instead
        with contextlib.suppress(OSError):
            _send(sock, {"ready": False, "error": f"{type(exc).__name__}: {exc}"})
        return 1
    try:
        _send(sock, {"ready": True, "env": env})
    except OSError:                     # the launcher went while we imported (Ctrl-C at
        return 0                        # its start): nothing to serve, nothing to say
    req = _serve(sock)
    if req is None:
        return 0
    return _become(req)


# -- the launcher's side ------------------------------------------------------------------

class ZygoteError(RuntimeError):
    """The fork server could not start or has gone: exec instead."""


class ForkedProc:
    """A node forked by the server, with the part of :class:`subprocess.Popen`'s interface
    the launchers use."""

    def __init__(self, pid: int, args: list[str], stdin: Any, pidfd: int | None) -> None:
        self.pid = pid
        self.args = args
        self.stdin = stdin
        self.returncode: int | None = None
        self._done = threading.Event()
        self._pidfd = pidfd            # the server's, opened before it could reap the child

    def _ended(self, rc: int) -> None:
        self.returncode = rc
        self._done.set()

    def __del__(self) -> None:
        # closed only here: a signal sent as the status arrives must not find the number
        # of its pidfd reused by another file
        if self._pidfd is not None:
            with contextlib.suppress(OSError):
                os.close(self._pidfd)

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._done.wait(timeout):
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return self.returncode if self.returncode is not None else -9

    def send_signal(self, sig: int) -> None:
        """As Popen's: nothing for a process that has ended (its status may be on its
        way)."""
        if self.returncode is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            if self._pidfd is not None:
                signal.pidfd_send_signal(self._pidfd, sig)
            else:
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Zygote:
    """The launcher's handle on its fork server (one per launcher process)."""

    def __init__(self, start_timeout_s: float = 120.0) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cloudwing.deploy.launch.zygote", str(theirs.fileno())],
            pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, start_new_session=True)
        theirs.close()
        self.sock = ours
        self._lock = threading.Lock()
        self._next = 0
        self._replies: dict[int, list[Any]] = {}
        self._procs: dict[int, ForkedProc] = {}
        self._early: dict[int, int] = {}          # exits reported before their pid reply
        self.alive = False
        if not select.select([ours], [], [], start_timeout_s)[0]:
            self.close()
            raise ZygoteError(f"the fork server was not ready after {start_timeout_s:g} s")
        ready = self._recv()
        if not ready or not ready.get("ready"):
            self.close()
            raise ZygoteError((ready or {}).get("error", "the fork server ended"))
        self.env: dict[str, str] = ready["env"]
        self.alive = True
        threading.Thread(target=self._read, name="zygote-reader", daemon=True).start()

    def _recv(self) -> dict[str, Any] | None:
        try:
            data, fds, _, _ = socket.recv_fds(self.sock, _MAX_MSG, 1)
        except OSError:
            return None
        if not data:
            return None
        msg = json.loads(data)
        msg["pidfd"] = fds[0] if fds else None
        return msg

    def _read(self) -> None:
        while (msg := self._recv()) is not None:
            with self._lock:
                if "exit" in msg:
                    proc = self._procs.pop(msg["exit"], None)
                    if proc is None:
                        self._early[msg["exit"]] = msg["rc"]
                    else:
                        proc._ended(msg["rc"])
                else:
                    slot = self._replies.get(msg["id"])
                    if slot is not None:
                        slot.append(msg)
                        slot[0].set()
        with self._lock:                  # the server is gone: what it forked flies on,
            self.alive = False            # but no status will come; say they ended
            for slot in self._replies.values():
                slot[0].set()
            for proc in self._procs.values():
                _orphaned(proc)
            self._procs.clear()

    def fits(self, env: dict[str, str]) -> bool:
        """Whether a node with this environment may be forked (its imports see what the
        server's saw)."""
        return self.alive and env.get(SPAWN_ENV) != "exec" and import_env(env) == self.env

    def spawn(self, argv: list[str], env: dict[str, str], *, stdin: int, stdout: int,
              stderr: int, stdin_writer: Any = None, cpus: set[int] | None = None,
              entry: str = ENTRY, cwd: str | None = None,
              timeout_s: float = 30.0) -> ForkedProc:
        """Fork ``cloudwing argv...`` (``entry``: the ``module:function`` called with
        ``argv``, returning the exit status); ``stdin``, ``stdout``, ``stderr`` are the
        fds it gets (sent to the server, not closed here)."""
        umask = _umask()
        ev = threading.Event()
        with self._lock:
            if not self.alive:
                raise ZygoteError("the fork server has gone")
            self._next += 1
            rid = self._next
            slot: list[Any] = [ev]
            self._replies[rid] = slot
        req = {"id": rid, "entry": entry, "argv": list(argv), "env": env,
               "cwd": cwd or os.getcwd(), "umask": umask,
               "cpus": sorted(cpus or os.sched_getaffinity(0)),
               "nice": os.getpriority(os.PRIO_PROCESS, 0)}
        try:
            socket.send_fds(self.sock, [json.dumps(req).encode()], [stdin, stdout, stderr])
        except OSError as exc:
            raise ZygoteError(f"the fork server has gone: {exc}") from None
        if not ev.wait(timeout_s) and len(slot) < 2:
            # it may have forked the node all the same: exec'ing another would fly two
            self.alive = False
            raise CloudwingError(f"the fork server did not answer in {timeout_s:g} s")
        with self._lock:
            del self._replies[rid]
            if len(slot) < 2:              # the server died before it answered
                raise ZygoteError("the fork server has gone")
            proc = ForkedProc(slot[1]["pid"], list(argv), stdin_writer, slot[1]["pidfd"])
            early = self._early.pop(proc.pid, None)
            if early is None and self.alive:
                self._procs[proc.pid] = proc
        if early is not None:
            proc._ended(early)
        elif not self.alive:               # the server died after its answer
            _orphaned(proc)
        return proc

    def run(self, argv: list[str], env: dict[str, str], timeout_s: float,
            entry: str = ENTRY, cwd: str | None = None) -> subprocess.CompletedProcess:
        """``subprocess.run(..., capture_output=True, text=True)`` of a forked command:
        its stdin /dev/null, its stdout and stderr read to their end; killed and
        :class:`subprocess.TimeoutExpired` after ``timeout_s``."""
        pipes = [os.pipe(), os.pipe()]
        null = os.open(os.devnull, os.O_RDONLY)
        try:
            proc = self.spawn(argv, env, stdin=null, stdout=pipes[0][1], stderr=pipes[1][1],
                              entry=entry, cwd=cwd)
        finally:
            for fd in (null, pipes[0][1], pipes[1][1]):
                os.close(fd)
        out: list[list[bytes]] = [[], []]

        def drain(i: int) -> None:     # in pieces: what came is kept if the wait ends first
            with os.fdopen(pipes[i][0], "rb", buffering=0) as fh:
                while piece := fh.read(65536):
                    out[i].append(piece)
        readers = [threading.Thread(target=drain, args=(i,), daemon=True) for i in (0, 1)]
        for t in readers:
            t.start()
        try:
            rc = proc.wait(timeout_s)
        except BaseException:          # a timeout, Ctrl-C: not left running (as subprocess.run)
            proc.kill()
            raise
        for t in readers:              # what its own children still hold open is theirs
            t.join(5.0)
        text = [b"".join(o).decode(errors="replace") for o in out]
        return subprocess.CompletedProcess(list(argv), rc, text[0], text[1])

    def close(self) -> None:
        """Hang up (the server leaves; what it forked flies on)."""
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_RDWR)     # wakes the reader's recv, too
        with contextlib.suppress(OSError):
            self.sock.close()
        with contextlib.suppress(Exception):
            self.proc.wait(5.0)


def _umask() -> int:
    """This process's umask, read without setting it (which would race other threads)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _orphaned(proc: ForkedProc) -> None:
    """A child whose server died: its end is watched through its pidfd (or its pid), its
    status unknown (-9)."""
    def watch() -> None:
        if proc._pidfd is not None:
            poller = select.poll()
            poller.register(proc._pidfd, select.POLLIN)
            with contextlib.suppress(OSError):
                poller.poll()
        else:
            while True:
                try:
                    os.kill(proc.pid, 0)
                except ProcessLookupError:
                    break
                except OSError:
                    pass
                time.sleep(0.1)
        proc._ended(-9)
    threading.Thread(target=watch, name=f"orphan-{proc.pid}", daemon=True).start()


if __name__ == "__main__":
    sys.exit(_server_main(int(sys.argv[1])))
