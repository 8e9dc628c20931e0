"""What a fleet Cloud would save by flying a shard's UAVs in one compiled call (issue #10).

A Cloud calls its two compiled halves of a tick (``cloud_node.tick_kernel.sensor_tick``
and ``ack_tick``) once per UAV; each call pays numba's dispatch (type checks of five
arguments, boxing of the results) on top of the arithmetic.  This times both halves
called once per UAV from Python, against a compiled loop that calls the same kernels for
``--uavs`` UAVs in one call (the batched shard path's kernel part, which is not built), and
checks that both give the same bits.  Warm loops, best of ``--repeats``; it prints µs per
UAV and the ratio, and never asserts.

Run: ``python -m bench.profile_kernel_calls [--uavs 50] [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np
from numba import njit

from bench.common import paper_cloud
from cloudwing.cloud_node import tick_kernel as tk


@njit(cache=False)
def _sensor_many(KC: np.ndarray, S: np.ndarray, Y: np.ndarray, has: np.ndarray,
                 h_ref: np.ndarray, n_b: int) -> tuple:
    n = KC.shape[0]
    out, seqs = np.empty_like(S), np.empty((n, n_b, 4))
    for i in range(n):
        s, seq, _, _, _ = tk.sensor_tick(KC[i], S[i], Y[i], has[i], h_ref[i])
        out[i] = s
        seqs[i] = seq
    return out, seqs


@njit(cache=False)
def _ack_many(KC: np.ndarray, S: np.ndarray, U: np.ndarray) -> np.ndarray:
    out = np.empty_like(S)
    for i in range(KC.shape[0]):
        out[i] = tk.ack_tick(KC[i], S[i], U[i])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    c = paper_cloud()
    kc, s, n = c._kc, c._s, a.uavs
    y = tuple(np.linspace(0.0, 1.0, 11).tolist())
    u = np.full(4, 0.01)
    KC, S = np.tile(kc, (n, 1)), np.tile(s, (n, 1))
    Y, U = np.tile(np.array(y), (n, 1)), np.tile(u, (n, 1))
    has, h_ref = np.ones(n, dtype=np.bool_), np.full(n, 100.0)
    n_b = int(kc[tk.C_N_B])
    one_s, one_seq, *_ = tk.sensor_tick(kc, s, y, True, 100.0)
    many_s, many_seq = _sensor_many(KC, S, Y, has, h_ref, n_b)
    same = (np.array_equal(many_s[0], one_s, equal_nan=True)     # NaN: no PID step yet
            and np.array_equal(many_seq[0], one_seq)
            and np.array_equal(_ack_many(KC, S, U)[0], tk.ack_tick(kc, s, u), equal_nan=True))

    def best(f, calls: int) -> float:
        return min(timeit.repeat(f, number=calls, repeat=a.repeats)) / calls * 1e6

    def per_uav_sensor() -> None:
        for _ in range(n):
            tk.sensor_tick(kc, s, y, True, 100.0)

    def per_uav_ack() -> None:
        for _ in range(n):
            tk.ack_tick(kc, s, u)

    calls = max(1, 20000 // n)
    rows = [("sensor half", best(per_uav_sensor, calls) / n,
             best(lambda: _sensor_many(KC, S, Y, has, h_ref, n_b), calls) / n),
            ("ACK half", best(per_uav_ack, calls) / n,
             best(lambda: _ack_many(KC, S, U), calls) / n)]
    print(f"the Cloud's compiled tick, {n} UAVs, warm, best of {a.repeats}; the same bits "
          f"either way: {same}")
    print(f"{'half':12} {'one call per UAV':>17} {'one call for all':>17} {'ratio':>6}")
    for name, one, many in rows:
        print(f"{name:12} {one:14.2f} us {many:14.2f} us {many / one:6.2f}")


if __name__ == "__main__":
    main()
