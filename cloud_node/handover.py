"""Shard hand-over (issue #10): a Cloud shard that joins a flying fleet takes over, or
starts to follow, a UAV at a tick boundary with the exact state of the Cloud that
commands it.

Rendezvous hashing (:mod:`cloud_node.shards`) puts a new shard into each UAV's ranking and
leaves the others' order alone, so for a UAV the joiner ranks first or second:

- joiner first: it commands from tick T with epoch e + 1; the commander follows as the
  hot standby (taking over, should the joiner die, with e + 2); the old standby leaves;
- joiner second: it follows as the standby; the commander goes on; the old standby leaves.

The joiner asks the UAV's Clouds (a query on ``cloud/handover``, signed as a Cloud of the
flight); the commander answers at the boundary of tick T = its tick + :data:`MARGIN_TICKS`
(by then the joiner's subscriptions have long reached the router, so it holds every packet
of tick T on) with :meth:`cloud_node.cloud.Cloud.state`, and both go on from the decoded
state: the flight is the one without the hand-over, bit for bit, and the two Clouds stay
in step (with OSQP, N_c > 1: the solver's next iterate starts from its last solution, a
difference at its tolerance).  At most two Clouds follow a UAV and one commands: the
UAV takes the highest authenticated epoch, so a superseded Cloud cannot interleave.

The state is authenticated (the flight's link key) and still checked here field by
field: shapes, types, finite values, bounds.  Nothing a sender puts in it can make the
receiver allocate more than a Cloud's own state or run any code.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

import msgpack
import numpy as np

from cloudwing.common.packets import MAX_TICK, DecodeError

if TYPE_CHECKING:
    from cloudwing.cloud_node.cloud import Cloud

# A Cloud commands only with epochs that are its own: epoch = its index (mod EPOCH_STRIDE),
# the first primary 0, a lone hot standby 1, shard I index I.  So two Clouds never command
# with the same epoch, whatever they believe about each other, and the UAV (which follows
# the highest it has authenticated) can never take packets of two Clouds in one epoch.
EPOCH_STRIDE = 1025
DONE_TIMEOUT_S = 2.0  # a commander that stepped down commands again if the joiner is silent
DONE_RESEND_S = 0.2   # a joiner resends its "done" this often until that commander answers
DONE_SENDS = 5        # (and this many times at most: within DONE_TIMEOUT_S)
MARGIN_TICKS = 10     # the answer waits this many ticks: the joiner's routes are in place
MAX_AHEAD_TICKS = 100  # a commander refuses a hand-over it could not make sooner than this
ASK_TIMEOUT_S = 30.0  # one request's wait for an answer (the commander's expiry too)
ASKS = 3              # a joiner asks this often before it gives a UAV up
REASK_S = 1.0         # and waits this long between two requests
FORMAT = 1
_F8 = np.dtype("<f8")


def _arr(a: np.ndarray | None) -> bytes | None:
    return None if a is None else np.ascontiguousarray(a, dtype=_F8).tobytes()


def encode_state(st: dict[str, Any], changes: dict[str, Any]) -> bytes:
    """:meth:`Cloud.state` and the in-flight changes in force, as bytes (float64 raw:
    exact); ``changes``: scenario key -> value (``cloudwing cloud set``)."""
    bc = st["bc"]
    return msgpack.packb({
        "v": FORMAT, **{k: _arr(st[k]) for k in ("x_lon", "P_lon", "x_lat", "P_lat", "u_kf",
                                                  "d_lon", "d_lat")},
        "pid_h": list(st["pid_h"]), "pid_psi": list(st["pid_psi"]), "xi": float(st["xi"]),
        "psi_hat": float(st["psi_hat"]), "resyncs": int(st["resyncs"]),
        "bc": {"u": _arr(bc["u"]), "T": None if bc["T"] is None else [int(t) for t in bc["T"]],
               "tick": int(bc["tick"]), "i": int(bc["i"]),
               "sent": [[int(t), _arr(u), None] for t, u, T in bc["sent"]]},
        # a warm start that went non-finite (OSQP on extreme inputs) is not handed on
        "warm": [None if w is None or not (np.isfinite(w[0]).all() and np.isfinite(w[1]).all()
                                           and np.isfinite(w[2])) else
                 [_arr(w[0]), _arr(w[1]), float(w[2])] for w in st["warm"]],
        "set": changes}, use_bin_type=True)


MAX_CHANGES = 32
_KEY = re.compile(r"[a-z][a-z0-9_]*(\.[A-Za-z0-9_]+){1,2}")


def _unpack(raw: bytes) -> dict[str, Any]:
    try:
        obj = msgpack.unpackb(raw, raw=False, strict_map_key=True, max_bin_len=1 << 16,
                              max_array_len=1024, max_map_len=64, max_str_len=256)
    except Exception as exc:                  # msgpack raises several types for garbage
        raise DecodeError("not_msgpack", type(exc).__name__) from None
    if type(obj) is not dict or obj.get("v") != FORMAT:
        raise _bad("not a version-1 state")
    return obj


def changes_of(raw: bytes) -> dict[str, Any]:
    """The in-flight changes a state carries (``section.key`` or ``section.sub.key`` to a
    number, string or bool): the receiver builds its Cloud with them, then checks the
    rest of the state against that Cloud."""
    return _changes(_unpack(raw).get("set"))


def _changes(changes: Any) -> dict[str, Any]:
    if type(changes) is not dict or len(changes) > MAX_CHANGES or not all(
            type(k) is str and _KEY.fullmatch(k) for k in changes) or not all(
            type(v) in (int, float, str, bool) for v in changes.values()):
        raise _bad("set")
    return changes


def _bad(what: str) -> DecodeError:
    return DecodeError("bad_field", f"handover state: {what}")


def _float(v: Any, what: str, nan_ok: bool = False) -> float:
    if type(v) is not float or not (np.isfinite(v) or (nan_ok and v != v)):
        raise _bad(what)
    return v


def _int(v: Any, what: str, lo: int, hi: int) -> int:
    if type(v) is not int or not lo <= v <= hi:
        raise _bad(what)
    return v


def _array(v: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    if type(v) is not bytes or len(v) != 8 * int(np.prod(shape)):
        raise _bad(what)
    a = np.frombuffer(v, dtype=_F8).reshape(shape).astype(np.float64)   # own, writable
    if not np.isfinite(a).all():
        raise _bad(f"{what} not finite")
    return a


def _bc(bc: Any, lbc: dict[str, Any], keep: int) -> dict[str, Any]:
    if type(bc) is not dict or set(bc) != {"u", "T", "tick", "i", "sent"}:
        raise _bad("bc")
    n_b = lbc["u"].shape[0]
    T = bc["T"]
    if T is not None and (type(T) is not list or len(T) != n_b
                          or any(type(t) is not int or not -1 <= t <= MAX_TICK for t in T)):
        raise _bad("bc.T")
    sent = bc["sent"]
    if type(sent) is not list or len(sent) > keep:
        raise _bad("bc.sent")
    out_sent = []
    for e in sent:
        if type(e) is not list or len(e) != 3 or e[2] is not None:
            raise _bad("bc.sent entry")
        out_sent.append((_int(e[0], "bc.sent tick", 0, MAX_TICK),
                         _array(e[1], lbc["u"].shape, "bc.sent u"), None))
    return {"u": _array(bc["u"], lbc["u"].shape, "bc.u"),
            "T": None if T is None else np.array(T, dtype=np.int64),
            "tick": _int(bc["tick"], "bc.tick", -1, MAX_TICK),
            "i": _int(bc["i"], "bc.i", 1, n_b + 1), "sent": out_sent}


def _warm(warm: Any, sizes: list[Any]) -> list[Any]:
    if type(warm) is not list or len(warm) != len(sizes):
        raise _bad("warm")
    out: list[Any] = []
    for w, size in zip(warm, sizes, strict=True):
        if w is None:
            out.append(None)
            continue
        if size is None or type(w) is not list or len(w) != 3:
            raise _bad("warm start")
        rho = _float(w[2], "warm rho")
        if not rho > 0.0:
            raise _bad("warm rho")
        out.append((_array(w[0], (size[0],), "warm x"), _array(w[1], (size[1],), "warm y"),
                    rho))
    return out


def decode_state(raw: bytes, into: Cloud) -> tuple[dict[str, Any], dict[str, Any]]:
    """(state for :meth:`Cloud.restore`, in-flight changes) from :func:`encode_state`'s
    bytes, every field checked against the Cloud ``into`` (its own state's shapes, how
    many sent packets its Bc remembers, its OSQP's sizes): build that Cloud with
    :func:`changes_of` first."""
    like = into.state()
    keep, warm_sizes = into.handover_limits()
    obj = _unpack(raw)
    want = {"v", "x_lon", "P_lon", "x_lat", "P_lat", "u_kf", "d_lon", "d_lat", "pid_h",
            "pid_psi", "xi", "psi_hat", "resyncs", "bc", "warm", "set"}
    if set(obj) != want:
        raise _bad("fields")
    st: dict[str, Any] = {k: _array(obj[k], np.shape(like[k]), k)
                          for k in ("x_lon", "P_lon", "x_lat", "P_lat", "u_kf", "d_lon",
                                    "d_lat")}
    for k in ("pid_h", "pid_psi"):
        v = obj[k]
        if type(v) is not list or len(v) != 2:
            raise _bad(k)
        st[k] = (_float(v[0], k), _float(v[1], k, nan_ok=True))
    st["xi"], st["psi_hat"] = _float(obj["xi"], "xi"), _float(obj["psi_hat"], "psi_hat")
    st["resyncs"] = _int(obj["resyncs"], "resyncs", 0, MAX_TICK)
    st["bc"] = _bc(obj["bc"], like["bc"], keep)
    st["warm"] = _warm(obj["warm"], warm_sizes)
    return st, _changes(obj["set"])


def next_epoch(above: int, index: int) -> int:
    """The smallest epoch above ``above`` that belongs to the Cloud of ``index``."""
    n = above + 1
    return n + (index - n) % EPOCH_STRIDE


def shard_index(name: str) -> int | None:
    """``shardI`` -> I (1 .. EPOCH_STRIDE - 1); None for anything else."""
    num = name.removeprefix("shard")
    if name == num or not num.isdigit() or num.startswith("0"):
        return None
    i = int(num)
    return i if 1 <= i < EPOCH_STRIDE else None


def after_join(joiner_role: str, commanding: bool) -> str:
    """What a Cloud that serves the UAV does when a shard joins as ``joiner_role``:
    ``command`` (go on), ``follow`` (the commander steps down to standby at T) or
    ``leave`` (the old standby, once the joiner says it flies: at most two Clouds per
    UAV, and never none)."""
    if not commanding:
        return "leave"
    return "follow" if joiner_role == "primary" else "command"
