"""The Zenoh edge shared by the three nodes: key layout, session config, inbox, shutdown.

Key layout (every packet goes through the relay; nobody subscribes to another's tx):

    cloudwing/<uav>/uav/tx/sensors  -> relay -> cloudwing/<uav>/cloud/rx/sensors
    cloudwing/<uav>/cloud/tx/control -> relay -> cloudwing/<uav>/uav/rx/control
    cloudwing/<uav>/uav/tx/ack      -> relay -> cloudwing/<uav>/cloud/rx/ack
    cloudwing/<uav>/alive/{uav,cloud,relay}     liveliness tokens
    cloudwing/<uav>/relay/control               queryable: set profile, status
    cloudwing/<uav>/relay/events                profile changes, as JSON

Subscriber callbacks only put ``(tag, arrival_ns, bytes)`` on one queue; each node's
main thread does all the work, so the pure cores are never called concurrently.
Sessions are closed in ``finally`` (paper-notes §10: a session left open with a callback
subscriber hangs the process at exit).
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import zenoh

from cloudwing.common.errors import ConfigError, StartFailure
from cloudwing.common.packets import MAX_PACKET_BYTES
from cloudwing.common.pki import TlsFiles

ROOT = "cloudwing"
_TX = {"sensor": "uav/tx/sensors", "control": "cloud/tx/control", "ack": "uav/tx/ack"}
_RX = {"sensor": "cloud/rx/sensors", "control": "uav/rx/control", "ack": "cloud/rx/ack"}
DEFAULT_PORT = 7447
CLOSE_TIMEOUT_S = 4.0
# set when a session did not close in time: the CLI then leaves with os._exit, since the
# interpreter's own exit could wait on the stuck Zenoh runtime
SESSIONS_LEFT_OPEN: list[str] = []
MAX_INBOX = 20_000          # arrivals waiting to be read; beyond, dropped and counted
# and the bytes they hold: 20 000 packets of 64 KiB, or a few trunks of 32 MiB, would
# otherwise be gigabytes a sender decides (a lockstep burst of 1000 UAVs is ~0.5 MB)
MAX_INBOX_BYTES = 128 * 1024 * 1024
# the largest message a session reassembles (Zenoh's default: 1 GiB, which one sender
# could make every receiver buffer); above a trunk's 32 MiB (common.trunk)
MAX_MESSAGE_BYTES = 40 * 1024 * 1024
# a fleet process (tags (uav, name)): at most this many waiting per UAV, so a flood on one
# UAV's keys cannot crowd out the others' packets (issue #10 review)
PER_UAV_INBOX = 2_000
# set by the CLI: sessions are then closed by close_deferred() once the command has written
# its summary and recording, so nothing the node measured depends on Zenoh's teardown
DEFER_CLOSE: list[bool] = [False]
_DEFERRED: list[tuple[str, Any, list[Any]]] = []


def tx_key(uav_id: str, channel: str) -> str:
    return f"{ROOT}/{uav_id}/{_TX[channel]}"


def rx_key(uav_id: str, channel: str) -> str:
    return f"{ROOT}/{uav_id}/{_RX[channel]}"


def alive_key(uav_id: str, node: str, flight_id: int = 0) -> str:
    """Liveliness tokens are per flight, so two flights of one UAV id on one router do not
    see each other's nodes come and go."""
    return f"{ROOT}/{uav_id}/alive/{flight_id:x}/{node}"


def relay_control_key(uav_id: str) -> str:
    return f"{ROOT}/{uav_id}/relay/control"


def cloud_control_key(uav_id: str) -> str:
    return f"{ROOT}/{uav_id}/cloud/control"


def cloud_handover_key(uav_id: str) -> str:
    """Where a joining Cloud shard asks the UAV's Clouds for its state (issue #10)."""
    return f"{ROOT}/{uav_id}/cloud/handover"


def relay_events_key(uav_id: str) -> str:
    return f"{ROOT}/{uav_id}/relay/events"


def listed(ids: list[str], most: int = 5) -> str:
    """UAV ids for a log line: the first few, and how many more."""
    return ", ".join(ids[:most]) + (f" and {len(ids) - most} more" if len(ids) > most else "")


def check_uav_id(uav_id: str, flag: str = "--uav-id") -> str:
    if not uav_id or any(c in uav_id for c in "/*$?# ") or len(uav_id) > 64 \
            or uav_id.startswith("_"):
        raise ConfigError("command line", flag,
                          f"must be a non-empty key chunk without / * $ ? # or spaces, not "
                          f"starting with _ (cloudwing's own keys), got {uav_id!r}")
    return uav_id


# Transport lease by timing.  A killed process's link closes at once (its socket does); the
# lease only decides when a *silent* link counts as dead.  In lockstep, time is virtual:
# a node starved of CPU for a second on a loaded machine must not lose its session (and
# the packets in flight with it), which made lockstep flights differ from in-process ones.
LEASE_MS = {"realtime": 1000, "lockstep": 10000}
KEEP_ALIVE = 4          # keep-alive messages per lease


def link_settings(lease_ms: int, tls: dict[str, Any] | None = None) -> dict[str, Any]:
    """The Zenoh ``transport`` settings of every cloudwing session, and of the config files
    ``cloudwing keys`` writes.  Shared memory is off: Zenoh moves a payload over 3 KB to a
    peer on the same host through it, and each link's first such message took 10-25 ms (a
    fleet's trunks made every UAV's first ticks late); off, a local peer is reached over
    its TLS link like a remote one."""
    link: dict[str, Any] = {"tx": {"lease": lease_ms, "keep_alive": KEEP_ALIVE}}
    if tls is not None:
        link["tls"] = tls
    return {"link": link, "shared_memory": {"enabled": False}}


def _insert(conf: zenoh.Config, path: str, values: dict[str, Any]) -> None:
    """Each leaf of ``values`` under ``path``: a config file's other settings stay."""
    for k, v in values.items():
        if isinstance(v, dict):
            _insert(conf, f"{path}/{k}", v)
        else:
            conf.insert_json5(f"{path}/{k}", json.dumps(v))


@dataclass(frozen=True)
class ZenohOptions:
    mode: str = "client"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    scouting: bool = False
    lease_ms: int = LEASE_MS["realtime"]
    # congestion control of every publisher: DROP in real time (a put never blocks the
    # control loop; a packet that cannot leave now is a lost packet, which is what the
    # buffers are for); BLOCK in lockstep and for tools (exactness, not timeliness: a
    # lost relay notice once stalled a lockstep tick on a loaded machine)
    block_puts: bool = False
    # express: each put leaves at once in its own frame; a fleet process turns it off so
    # Zenoh batches what is queued (about 8x less CPU per message, issue #10's figures)
    express: bool = True
    # issue #11: a client started before its router waits this long for it (bounded)
    wait_for_router_s: float = 0.0
    # issue #13: the node's threads, Zenoh's included, at SCHED_FIFO of this priority (0:
    # the normal class); see set_rt_priority
    rt_priority: int = 0
    # issue #9: mutual TLS with the flight's CA; ``tls`` is the certificate this node
    # presents when it connects, ``tls_listen`` the one it listens with (the router's);
    # ``acl`` the router's access control (common/acl.py)
    tls: TlsFiles | None = None
    tls_listen: TlsFiles | None = None
    acl: dict[str, Any] | None = None

    @property
    def secure(self) -> bool:
        return self.tls is not None or self.tls_listen is not None

    def config(self) -> zenoh.Config:
        if self.mode not in ("peer", "client", "router"):
            raise ConfigError("command line", "--mode", f"must be peer, client or router, "
                              f"got {self.mode!r}")
        if self.config_file:
            p = Path(self.config_file)
            if not p.is_file():
                raise ConfigError(str(p), "<file>", "does not exist")
            try:
                conf = zenoh.Config.from_file(str(p))
            except Exception as exc:  # zenoh raises ZError with the parser's message
                raise ConfigError(str(p), "<file>",
                                  f"is not a valid Zenoh config ({exc})") from None
        else:
            conf = zenoh.Config()
        try:
            conf.insert_json5("mode", json.dumps(self.mode))
            # multicast scouting stays off unless asked for, by the flag or by the file
            if self.scouting or conf.get_json("scouting/multicast/enabled") in ("null", "false"):
                conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(self.scouting)))
            settings = link_settings(int(self.lease_ms))
            _insert(conf, "transport/link", settings["link"])
            if not _at_most(conf.get_json("transport/link/rx/max_message_size"),
                            MAX_MESSAGE_BYTES):
                conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
            if not self.config_file:          # a config file of the user's decides
                _insert(conf, "transport/shared_memory", settings["shared_memory"])
            if self.listen:
                conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
            if self.connect:
                conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        except Exception as exc:
            raise ConfigError("command line", "--listen/--connect",
                              f"not accepted by Zenoh ({exc})") from None
        if self.secure:
            self._secure(conf)
        return conf

    def _secure(self, conf: zenoh.Config) -> None:
        """TLS on every link, client certificates required, the router's ACL."""
        if self.tls_listen is None:         # not the router: it listens nowhere, so no
            conf.insert_json5("listen/endpoints", "[]")  # link can avoid the router's ACL
        for what, flag in (("listen", "--listen"), ("connect", "--connect")):
            eps = json.loads(conf.get_json(f"{what}/endpoints") or "[]")
            # a config file may key endpoints by mode: check every one of them
            for ep in _flatten(eps):
                if not str(ep).startswith("tls/"):
                    raise ConfigError("command line", flag, f"{ep}: this flight's links are "
                                      f"mutual TLS, use tls/{str(ep).split('/', 1)[-1]} "
                                      "(--no-tls or --insecure for plain TCP)")
        own = self.tls or self.tls_listen
        assert own is not None
        tls: dict[str, Any] = {"root_ca_certificate": str(own.ca), "enable_mtls": True,
                               "verify_name_on_connect": True}
        if self.tls_listen is not None:
            tls |= {"listen_certificate": str(self.tls_listen.cert),
                    "listen_private_key": str(self.tls_listen.key)}
        if self.tls is not None:
            tls |= {"connect_certificate": str(self.tls.cert),
                    "connect_private_key": str(self.tls.key)}
        conf.insert_json5("transport/link/tls", json.dumps(tls))
        if self.acl is not None and conf.get_json("access_control/enabled") != "true":
            # (an access control of the user's own config file is kept as it is)
            conf.insert_json5("access_control", json.dumps(self.acl))


def _flatten(eps: Any) -> list[Any]:
    if isinstance(eps, dict):
        return [e for v in eps.values() for e in _flatten(v)]
    return list(eps) if isinstance(eps, list) else [eps] if eps else []


def _at_most(value_json: str, limit: int) -> bool:
    """A config's size (JSON text) is a number no larger than ``limit``."""
    try:
        return int(json.loads(value_json)) <= limit
    except (TypeError, ValueError):
        return False


def _size(item: Arrival) -> int:
    """The bytes an arrival holds, as the inbox counts them."""
    return len(item.data) if isinstance(item.data, bytes) else item.size


def _count(counts: dict[str, int], tag: Any) -> None:
    name = tag if isinstance(tag, str) else "/".join(map(str, tag))
    counts[name] = counts.get(name, 0) + 1


def _direct(f: Callable[[Any], None]) -> Any:
    """``f`` run on Zenoh's own thread.  zenoh-python's default (``indirect=True``)
    starts a Python thread per subscriber and hands it every sample: one more thread
    wake-up per packet, and a thread per UAV and key in a fleet process.  Direct
    callbacks cut the CPU per UAV-tick of a 50-UAV fleet on per-UAV keys by 35-45 % in
    every process (docs/scaling.md).  Safe here because a callback only puts a tuple on
    the inbox (or drops a query), and every zenoh-python call of the main thread
    releases the GIL while it waits (zenoh-python 1.10: ``utils::wait``), so Zenoh's
    thread cannot wait for the GIL behind a lock the main thread holds."""
    return zenoh.handlers.Callback(f, indirect=False)


class Arrival(NamedTuple):   # one per packet, made on Zenoh's thread: a tuple is cheapest
    tag: Any            # what the subscription was declared with (a name, or (uav, name))
    t_mono_ns: int
    t_wall_ns: int
    data: Any
    size: int = 0       # bytes held besides a bytes ``data`` (a query's payload)


_WAKE = Arrival("wake", 0, 0, None)      # put by StopFlag.trip; ZenohNode.get drops it
_OPEN_INBOXES: list[queue.SimpleQueue] = []   # of the open ZenohNodes, for StopFlag.trip
STOP_ON_EOF = "CLOUDWING_STOP_ON_EOF"   # set by the launcher: EOF on stdin means stop


class StopFlag:
    """Set by SIGINT/SIGTERM; the main loops poll it and leave through their finally."""

    def __init__(self) -> None:
        self.event = threading.Event()

    def trip(self) -> None:
        """Set the flag and wake every node blocked in :meth:`ZenohNode.get`.  The wake-up
        is needed: CPython 3.11's ``SimpleQueue.get(timeout)``, interrupted by a signal
        near the end of its timeout, computes a negative remainder and then waits with no
        timeout at all; a lockstep Cloud with nothing arriving never returned from it, and
        ignored SIGINT, SIGTERM and EOF alike (seen in clean-clone test runs)."""
        self.event.set()
        for q in list(_OPEN_INBOXES):
            q.put(_WAKE)

    def install(self) -> StopFlag:
        def handler(signum: int, _frame: Any) -> None:
            self.trip()
        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        if os.environ.get(STOP_ON_EOF) == "1":
            threading.Thread(target=self._watch_stdin, name="stop-on-eof", daemon=True).start()
        return self

    def _watch_stdin(self) -> None:
        """A launcher's second way to ask for a stop, independent of signal delivery: it
        closes the node's stdin."""
        try:           # the raw fd: a buffered reader's lock would block interpreter exit
            while os.read(0, 4096):
                pass
        except OSError:
            pass
        self.trip()

    @property
    def set(self) -> bool:
        return self.event.is_set()


RT_PRIORITY_MAX = 99


def set_rt_priority(priority: int) -> str:
    """Put the calling thread, and every thread it starts from now on, in SCHED_FIFO at
    ``priority``; why it could not, or "".

    A lockstep tick is a chain of wake-ups across three processes and their Zenoh
    threads.  In the normal class a woken thread often waits for a core that another
    thread holds; in SCHED_FIFO it takes one at once.  Measured here (a 2-core VM):
    lockstep flights 1.27x faster (bench_distributed --modes tls tls-fifo).  Real-time
    flights measured a worse p99 and more missed deadlines, so it is a choice, not a
    default.  Threads started before the session (stop-on-EOF's reader) keep their class.
    The nodes block whenever they wait, and the kernel keeps 5 % of every second for the
    normal class (sched_rt_runtime_us), so a busy node cannot lock the machine up."""
    if not 1 <= priority <= RT_PRIORITY_MAX:
        return f"must be in 1..{RT_PRIORITY_MAX}"
    if not hasattr(os, "sched_setscheduler"):
        return "real-time scheduling is Linux's"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return "not permitted (root, CAP_SYS_NICE or an rtprio limit is needed: ulimit -r)"
    except OSError as exc:
        return f"refused ({exc.strerror or exc})"
    return ""


@dataclass
class ZenohNode:
    """One session with its publishers, subscribers, tokens and the inbox they feed."""
    name: str
    uav_id: str
    options: ZenohOptions
    flight_id: int = 0
    session: Any = None
    inbox: queue.SimpleQueue = field(default_factory=queue.SimpleQueue)
    alive: dict[str, bool] = field(default_factory=dict)
    inbox_full: dict[str, int] = field(default_factory=dict)   # arrivals dropped, by tag
    # payloads larger than their subscription takes: dropped before they are copied
    too_large: dict[str, int] = field(default_factory=dict)
    _bytes: int = 0                                          # of the payloads waiting
    _keep: list[Any] = field(default_factory=list)
    _queued: dict[str, int] = field(default_factory=dict)   # a fleet's waiting, per UAV
    _lock: threading.Lock = field(default_factory=threading.Lock)
    # how its threads are scheduled (--rt-priority), for the summaries
    scheduling: str = "normal"

    def wait_for_router(self) -> None:
        """A client started before its router: wait (boundedly, saying for what) until one
        of its connect endpoints accepts a TCP connection, else a one-line error."""
        o = self.options
        addrs = [a for a in (_host_port(ep) for ep in o.connect) if a is not None]
        if o.mode != "client" or not addrs or o.wait_for_router_s <= 0:   # a peer needs none
            return
        end = time.monotonic() + o.wait_for_router_s
        said = 0.0
        while True:
            for host, port in addrs:
                try:
                    socket.create_connection((host, port), timeout=0.5).close()
                    return
                except OSError:
                    pass
            now = time.monotonic()
            if now >= end:
                if len(addrs) < len(o.connect):
                    return        # an endpoint this cannot probe (quic, unix): Zenoh's turn
                raise StartFailure("zenoh", ", ".join(o.connect), f"no router answered within "
                                  f"{o.wait_for_router_s:g} s (start the relay, or the "
                                  "router, first; or wait longer with --wait-for-router-s)")
            if now - said >= 5.0:
                print(f"[{self.name}] waiting for the router at {', '.join(o.connect)} "
                      f"(up to {end - now:.0f} s more)", file=sys.stderr, flush=True)
                said = now
            time.sleep(0.25)

    def open(self) -> ZenohNode:
        self.wait_for_router()
        conf = self.options.config()
        rt = self.options.rt_priority
        if rt:                                # before the session: its threads inherit it
            why = set_rt_priority(rt)
            self.scheduling = f"normal (--rt-priority {rt}: {why})" if why else f"fifo {rt}"
            if why:
                print(f"[{self.name}] --rt-priority {rt}: {why}; normal scheduling",
                      file=sys.stderr, flush=True)
        try:
            self.session = zenoh.open(conf)
        except Exception as exc:
            if self.options.secure:
                o = self.options
                where = (o.listen if o.mode == "router" or not o.connect else o.connect)
                raise StartFailure("tls", where[0] if where else "session",
                                   tls_failure(o.config)) from None
            raise StartFailure("zenoh", "session", f"could not be opened ({exc})") from None
        _OPEN_INBOXES.append(self.inbox)
        return self

    def publisher(self, key: str, block: bool | None = None) -> Any:
        """Express unless the options say batch; congestion control from the options unless
        given."""
        block = self.options.block_puts if block is None else block
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key, express=self.options.express,
                                             congestion_control=cc)
        self._keep.append(pub)
        return pub

    def post(self, item: Arrival, capped: bool = False) -> bool:
        """Into the inbox, unless it is full (``capped``: a packet or query, which a
        stranger can send; liveliness and internal events always go in): MAX_INBOX
        arrivals or MAX_INBOX_BYTES of payload waiting; False if dropped, and counted in
        ``inbox_full``.  A fleet's arrivals also count against their UAV's
        PER_UAV_INBOX."""
        tag = item.tag
        size = _size(item)
        with self._lock:
            full = capped and (self.inbox.qsize() >= MAX_INBOX
                               or self._bytes + size > MAX_INBOX_BYTES)
            if not full and isinstance(tag, tuple):
                n = self._queued.get(tag[0], 0)
                full = capped and n >= PER_UAV_INBOX
                if not full:
                    self._queued[tag[0]] = n + 1
            if full:
                _count(self.inbox_full, tag)
                return False
            self._bytes += size
        self.inbox.put(item)
        return True

    def subscribe(self, key: str, tag: Any, max_bytes: int = MAX_PACKET_BYTES) -> Any:
        """Arrivals on ``key``, tagged ``tag``; a payload over ``max_bytes`` is dropped
        (counted in ``too_large``) before it is copied out of Zenoh."""
        def on_sample(sample: Any) -> None:
            payload = sample.payload
            if not self._too_large(tag, len(payload), max_bytes):
                self.post(Arrival(tag, time.monotonic_ns(), time.time_ns(),
                                  payload.to_bytes()), capped=True)
        sub = self.session.declare_subscriber(key, _direct(on_sample))
        self._keep.append(sub)
        return sub

    def _too_large(self, tag: Any, n: int, limit: int) -> bool:
        """A payload of ``n`` bytes over ``limit``: counted in ``too_large``, to be dropped
        before it is copied out of Zenoh."""
        if n <= limit:
            return False
        with self._lock:
            _count(self.too_large, tag)
        return True

    def drops(self) -> dict[str, dict[str, int]]:
        """What this node's inbox refused, by tag: for the summaries."""
        with self._lock:
            return {"inbox_full": dict(self.inbox_full), "inbox_too_large": dict(self.too_large)}

    def process_summary(self) -> dict[str, Any]:
        """What a node's summary says of its process: the inbox's refusals and how its
        threads were scheduled."""
        return {**self.drops(), "scheduling": self.scheduling}

    def queryable(self, key: str, tag: Any) -> Any:
        def on_query(query: Any) -> None:
            n = 0 if query.payload is None else len(query.payload)
            if self._too_large(tag, n, MAX_PACKET_BYTES) or not self.post(   # a packet's size
                    Arrival(tag, time.monotonic_ns(), time.time_ns(), query, n), capped=True):
                query.drop()
        q = self.session.declare_queryable(key, _direct(on_query))
        self._keep.append(q)
        return q

    def declare_alive(self, uav_id: str | None = None, flight_id: int | None = None,
                      name: str | None = None) -> Any:
        """This node's token for its UAV, or (a fleet's Cloud or relay) for ``uav_id``;
        ``name``: the role it holds there (a shard: ``cloud`` or ``standby``).  Returned,
        for a role that changes (a shard hand-over undeclares it)."""
        token = self.session.liveliness().declare_token(alive_key(
            uav_id or self.uav_id, name or self.name, self.flight_id if flight_id is None
            else flight_id))
        self._keep.append(token)
        return token

    def undeclare(self, entity: Any) -> None:
        """Undeclare a token or subscriber this node declared (a role it gave up), on a
        thread of its own: an undeclare can block for Zenoh's ~10 s timeout
        (eclipse-zenoh/zenoh#2675), and the caller is a control loop."""
        if entity not in self._keep:
            return
        self._keep.remove(entity)

        def run() -> None:
            try:
                entity.undeclare()
            except Exception:  # already gone with a dead link: nothing left to undeclare
                pass
        threading.Thread(target=run, name=f"{self.name}-undeclare", daemon=True).start()

    def ask(self, key: str, payload: bytes, tag: Any, timeout_s: float,
            replies: int = 4) -> None:
        """A query that does not block: each reply's bytes arrive tagged ``tag``, then
        ``None`` when the query is over (all answered, or ``timeout_s`` passed).  The
        first ``replies`` go in even when the inbox is full (a flood on another key must
        not cost this node the answer it asked for); any more are dropped."""
        left = [replies]

        def on_reply(reply: Any) -> None:
            if reply.ok is not None and left[0] > 0:
                left[0] -= 1
                self.post(Arrival(tag, time.monotonic_ns(), time.time_ns(),
                                  reply.ok.payload.to_bytes()))

        def on_done() -> None:
            self.post(Arrival(tag, time.monotonic_ns(), time.time_ns(), None))
        self.session.get(key, zenoh.handlers.Callback(on_reply, on_done), payload=payload,
                         timeout=timeout_s, target=zenoh.QueryTarget.ALL,
                         consolidation=zenoh.ConsolidationMode.NONE)

    def watch_alive(self, nodes: tuple[str, ...],
                    on_change: Callable[[str, bool], None] | None = None, *,
                    uav_id: str | None = None, flight_id: int | None = None,
                    tag: Any = "alive") -> dict[str, bool]:
        """Track the liveliness tokens of other nodes of a UAV (this node's own, or
        ``uav_id``'s in a fleet) in the dict returned (``self.alive`` for its own); each
        change is also an arrival tagged ``tag``."""
        alive: dict[str, bool] = self.alive if uav_id is None else {}
        for n in nodes:
            alive[n] = False

        def on_sample(sample: Any) -> None:
            node = str(sample.key_expr).rsplit("/", 1)[-1]
            if node in alive:
                up = sample.kind == zenoh.SampleKind.PUT
                alive[node] = up
                self.post(Arrival(tag, time.monotonic_ns(), time.time_ns(), (node, up)))
                if on_change is not None:
                    on_change(node, up)
        self._keep.append(self.session.liveliness().declare_subscriber(
            alive_key(uav_id or self.uav_id, "*", self.flight_id if flight_id is None
                      else flight_id), _direct(on_sample), history=True))
        return alive

    def get(self, timeout_s: float) -> Arrival | None:
        try:
            item = self.inbox.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            return None
        if item is _WAKE:
            return None
        size = _size(item)
        if isinstance(item.tag, tuple) or size:
            with self._lock:
                if isinstance(item.tag, tuple):
                    self._queued[item.tag[0]] -= 1
                self._bytes -= size
        return item

    def close(self) -> None:
        if self.inbox in _OPEN_INBOXES:
            _OPEN_INBOXES.remove(self.inbox)
        if self.session is not None:
            keep, self._keep = list(reversed(self._keep)), []
            session, self.session = self.session, None
            if DEFER_CLOSE[0]:
                _DEFERRED.append((self.name, session, keep))
            else:
                _close_bounded(self.name, session, keep)


def close_deferred() -> None:
    """Close the sessions whose close was deferred (see ``DEFER_CLOSE``)."""
    while _DEFERRED:
        _close_bounded(*_DEFERRED.pop())


def _close_bounded(name: str, session: Any, declared: list[Any] | None = None) -> None:
    """Undeclare what was declared and close the session, but give up after
    CLOSE_TIMEOUT_S: with peers leaving at the same moment Zenoh's close (and an
    undeclare) can block for its own ~10 s timeout (eclipse-zenoh/zenoh#2675), and a node
    must still write its summary and finish its recording before a supervisor escalates
    to SIGKILL."""
    errors: list[str] = []

    def run() -> None:
        for obj in declared or ():
            try:
                obj.undeclare()
            except Exception:  # already gone with a dead link: nothing left to undeclare
                pass
        try:
            session.close()
        except Exception as exc:
            errors.append(str(exc))
    t = threading.Thread(target=run, name=f"{name}-zenoh-close", daemon=True)
    t0 = time.monotonic()
    t.start()
    t.join(CLOSE_TIMEOUT_S)
    if t.is_alive():
        SESSIONS_LEFT_OPEN.append(name)
        print(f"[{name}] zenoh session did not close in {CLOSE_TIMEOUT_S:g} s; leaving it",
              file=sys.stderr, flush=True)
    elif errors:
        print(f"[{name}] zenoh session close: {errors[0]}", file=sys.stderr, flush=True)
    elif time.monotonic() - t0 > 1.0:
        print(f"[{name}] zenoh session took {time.monotonic() - t0:.1f} s to close",
              file=sys.stderr, flush=True)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")
# (what Zenoh's WARN log says, what it means); "peer" lines are this node's verdict on
# the router's certificate, "alert" lines the router's verdict on this node's
TLS_CAUSES: tuple[tuple[str, str], ...] = (
    ("CertificateRequired", "no client certificate: the router requires one"),
    ("received fatal alert: CertificateExpired", "this node's certificate has expired"),
    ("invalid peer certificate: Expired", "the router's certificate has expired"),
    ("received fatal alert: UnknownCA", "unknown CA: the router does not trust this node's "
     "certificate (it is from another flight's CA)"),
    ("received fatal alert: BadCertificate", "the router refused this node's certificate"),
    ("invalid peer certificate: UnknownIssuer", "unknown CA: the router's certificate is not "
     "from this flight's CA"),
    ("invalid peer certificate: BadSignature", "unknown CA: the router's certificate is not "
     "from this flight's CA"),
    ("NotValidForName", "wrong name: the router's certificate does not name the address "
     "dialled (make the keys with --host ADDRESS)"),
    ("NotValidYet", "a certificate is not valid yet (check the clocks)"),
    ("Connection refused", "nothing is listening there"),
    ("Address already in use", "the address is in use (another router on that port?)"),
    ("Can not create a new TLS listener", "cannot listen there with this certificate"),
)


def tls_failure(config: Callable[[], zenoh.Config]) -> str:
    """Why a TLS session could not be opened, read from Zenoh's own WARN log: Zenoh
    raises only "Unable to connect", so the open is tried once more with its log sent
    to a file (it writes to stdout, which is the node's summary channel otherwise)."""
    with tempfile.TemporaryFile() as log:
        sys.stdout.flush()
        saved = os.dup(1)
        os.dup2(log.fileno(), 1)
        try:
            zenoh.init_log_from_env_or("warn")
            try:
                zenoh.open(config()).close()
            except Exception as exc:  # the failure being explained
                print(f"open: {exc}", flush=True)
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
        log.seek(0)
        text = _ANSI.sub("", log.read().decode("utf-8", "replace"))
    wrong = re.search(r'certificate not valid for name "([^"]+)"', text)
    if wrong:
        return (f"wrong name: the router's certificate is not valid for {wrong[1]}; make the "
                f"flight's keys with --host {wrong[1]}")
    for needle, cause in TLS_CAUSES:
        if needle in text:
            return cause
    lines = [ln for ln in text.splitlines() if " WARN " in ln or ln.startswith("open: ")]
    last = lines[-1].split(": ", 1)[-1] if lines else "no reason logged"
    return "could not be opened: " + re.sub(r"\s+at /\S+", "", last)


def _shown(ep: str) -> str:
    """A default endpoint as a node uses it: TLS unless --insecure."""
    return f"{default_endpoint(ep, True)} ({ep} with --insecure)"


def add_zenoh_args(p: Any, default_mode: str = "client", default_listen: str | None = None,
                   default_connect: str | None = f"tcp/127.0.0.1:{DEFAULT_PORT}",
                   rt_priority: bool = True) -> None:
    """The Zenoh flags of a command; ``rt_priority``: it flies (a tool does not)."""
    g = p.add_argument_group("Zenoh")
    g.add_argument("--uav-id", default="uav1", help="UAV this node serves (default uav1)")
    g.add_argument("--mode", choices=("peer", "client", "router"), default=default_mode,
                   help=f"Zenoh session mode (default {default_mode})")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tls/0.0.0.0:7447 (repeatable)"
                   + (f"; default {_shown(default_listen)}" if default_listen else ""))
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to connect to (repeatable)"
                   + (f"; default {_shown(default_connect)}" if default_connect else ""))
    g.add_argument("--zenoh-config", default=None, metavar="FILE.json5",
                   help="a Zenoh config file; the flags above override its values")
    g.add_argument("--scouting", action="store_true",
                   help="enable multicast scouting (off by default)")
    g.add_argument("--lease-ms", type=int, default=None,
                   help=f"transport lease: a silent link is declared dead after about this "
                   f"(default {LEASE_MS['realtime']} in real time, {LEASE_MS['lockstep']} in "
                   f"lockstep, where a loaded machine must not end a session mid-flight)")
    if rt_priority:
        g.add_argument("--rt-priority", type=int, default=0, metavar="N",
                       help="run this node's main thread and Zenoh's threads in SCHED_FIFO at "
                       f"priority N (1-{RT_PRIORITY_MAX}; Linux, root or CAP_SYS_NICE): lockstep "
                       "flights ran 1.27x faster here; default 0, normal scheduling")
    g.add_argument("--wait-for-router-s", type=float, default=30.0, metavar="S",
                   help="a client started before its router waits this long for it, saying "
                   "so every 5 s (default 30; 0: fail at once)")
    p.set_defaults(_default_listen=default_listen, _default_connect=default_connect)


def _host_port(ep: str) -> tuple[str, int] | None:
    """(host, port) of a tcp/ or tls/ endpoint, else None."""
    proto, _, rest = ep.partition("/")
    if proto not in ("tcp", "tls") or ":" not in rest:
        return None
    host, _, port = rest.split("#", 1)[0].rpartition(":")
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        return None


def default_endpoint(ep: str, secure: bool) -> str:
    """The flags' defaults name tcp/; a secure node dials the same address over TLS."""
    return "tls/" + ep.split("/", 1)[1] if secure and ep.startswith("tcp/") else ep


def rt_priority_of(args: Any) -> int:
    """A command line's --rt-priority (0 where it has none), or a ConfigError: a node's
    and a launcher's one check, before anything starts."""
    rt = getattr(args, "rt_priority", 0) or 0
    if not 0 <= rt <= RT_PRIORITY_MAX:
        raise ConfigError("command line", "--rt-priority",
                          f"must be in 0..{RT_PRIORITY_MAX} (0: normal scheduling), got {rt}")
    return rt


def zenoh_options(args: Any, tls: TlsFiles | None = None, tls_listen: TlsFiles | None = None,
                  acl: dict[str, Any] | None = None) -> ZenohOptions:
    secure = tls is not None or tls_listen is not None
    listen = args.listen if args.listen is not None else (
        [default_endpoint(args._default_listen, secure)]
        if args._default_listen and not args.zenoh_config else [])
    connect = args.connect if args.connect is not None else (
        [default_endpoint(args._default_connect, secure)]
        if args._default_connect and not args.zenoh_config else [])
    lease_ms = args.lease_ms if getattr(args, "lease_ms", None) is not None else \
        LEASE_MS["lockstep" if getattr(args, "timing", None) == "lockstep" else "realtime"]
    if lease_ms < 100:
        raise ConfigError("command line", "--lease-ms", f"must be >= 100, got {lease_ms}")
    rt = rt_priority_of(args)
    return ZenohOptions(mode=args.mode, listen=tuple(listen), connect=tuple(connect),
                        config_file=args.zenoh_config, scouting=args.scouting,
                        lease_ms=lease_ms,
                        wait_for_router_s=max(0.0, getattr(args, "wait_for_router_s", 0.0)),
                        rt_priority=rt,
                        block_puts=getattr(args, "timing", None) == "lockstep",
                        express=not getattr(args, "batch", False),   # fleet --batch
                        tls=tls, tls_listen=tls_listen, acl=acl)
