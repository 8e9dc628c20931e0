"""Controller buffer Bc, Algorithm 1 (on-Cloud): tells the KFLN what the actuator applied.

Line by line (1-based index i, buffer length N_B):

    if ACK = 1:  i <- 1;  Bc.u <- P_MPC.u;  Bc.T <- P_MPC.T        (line 3)
                 u_KF <- Bc.u(i);  i <- i + 1                       (line 4)
    else if i <= N_B:  u_KF <- Bc.u(i);  i <- i + 1                 (lines 6-7)
    else:              u_KF <- Bc.u(N_B)                            (line 9)

With truthful ACKs this reproduces Ba tick for tick.  Two documented extensions, off by
default: ``sync_late=True`` lets an ACK that names an older packet (taken late, after a
network delay) load that packet from the last N_B sent, with i set to its age;
``follow_reports=True`` keeps a few more sent packets so that ``reported``/``resync`` can
put Bc in step with what Ba says (in each sensor packet) it applied, when ACKs are lost.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np


class ControllerBuffer:
    def __init__(self, N_B: int, initial_u: np.ndarray, sync_late: bool = False,
                 follow_reports: bool = False) -> None:
        if N_B < 1:
            raise ValueError(f"buffer length N_B must be >= 1, got {N_B}")
        self.N_B = N_B
        self.u = np.tile(np.asarray(initial_u, dtype=float).reshape(1, -1), (N_B, 1))
        self._u_initial = self.u[0].copy()
        self._T: np.ndarray | None = np.zeros(N_B, dtype=np.int64)
        self.tick = -1          # generation tick of the stored packet
        self.i = 1              # Algorithm 1's index (1-based)
        self.sync_late = sync_late
        # sent packets remembered: the last N_B for a late ACK; a report from Ba can name
        # an older one (Ba holds its last element past N_B), so a few more for that
        self._keep = N_B + 4 if follow_reports else (N_B if sync_late else 0)
        self._sent: OrderedDict[int, tuple[np.ndarray, np.ndarray | None]] = OrderedDict()

    def _load(self, tick: int, u: np.ndarray, T: np.ndarray | None) -> None:
        n = min(len(u), self.N_B)
        if n == self.N_B:
            self.u = u[: self.N_B]     # packets are never modified once sent: no copy
        else:
            self.u = np.empty((self.N_B, u.shape[1]))
            self.u[:n] = u[:n]
            self.u[n:] = u[n - 1]      # a shorter sequence is held at its last element
        self._T = T
        self.tick = tick

    @property
    def T(self) -> np.ndarray:
        """Bc.T of Algorithm 1: the timestamps (ticks) of the stored sequence."""
        if self._T is None:
            return np.arange(self.tick, self.tick + self.N_B, dtype=np.int64)
        return np.asarray(self._T[: self.N_B], dtype=np.int64)

    def step(self, k: int, sent_u: np.ndarray, sent_T: np.ndarray | None,
             acked_tick: int) -> np.ndarray:
        """u_KF(k), given the packet sent at tick k and the ACK for tick k.

        ``acked_tick`` is the generation tick of the packet the UAV reports having taken
        at tick k (k: this tick's packet, ACK = 1), or -1 for none / ACK lost (ACK = 0).
        ``sent_T`` None means consecutive ticks from k (what the Cloud sends).
        """
        if self._keep:
            self._sent[k] = (sent_u, sent_T)
            while len(self._sent) > self._keep:
                self._sent.popitem(last=False)
        if acked_tick == k:                                   # ACK = 1
            self._load(k, sent_u, sent_T)
            self.i = 1
        elif self.sync_late and 0 <= acked_tick < k and k - acked_tick < self.N_B \
                and acked_tick in self._sent:
            u, T = self._sent[acked_tick]
            self._load(acked_tick, u, T)
            self.i = k - acked_tick + 1
        if self.i <= self.N_B:
            u_kf = self.u[self.i - 1]
            self.i += 1
        else:
            u_kf = self.u[self.N_B - 1]
        return u_kf

    def reported(self, ba_tick: int, ba_index: int) -> np.ndarray | None:
        """The input Ba reports having applied: element ``ba_index`` of the packet sent at
        ``ba_tick`` (the initial input before any packet); None if no longer remembered."""
        if ba_tick < 0:
            return self._u_initial
        sent = self._sent.get(ba_tick)
        if sent is None:
            return None
        u = sent[0]
        return u[min(ba_index, len(u) - 1)]

    def resync(self, k: int, ba_tick: int) -> None:
        """Put Bc in step with Ba, which at tick k-1 played the packet of ``ba_tick``."""
        if ba_tick >= 0:
            self._load(ba_tick, *self._sent[ba_tick])
            self.i = (k - 1 - ba_tick) + 2

    # ---------------------------------------------------- shard hand-over (issue #10)
    @property
    def keep(self) -> int:
        """How many sent packets the buffer remembers."""
        return self._keep

    def state(self) -> dict[str, object]:
        """Everything that changes from tick to tick, to go on with elsewhere."""
        return {"u": self.u.copy(), "T": None if self._T is None else self._T.copy(),
                "tick": self.tick, "i": self.i,
                "sent": [(t, u.copy(), None if T is None else T.copy())
                         for t, (u, T) in self._sent.items()]}

    def restore(self, st: dict[str, object]) -> None:
        """The buffer as :meth:`state` left it (the caller checked shapes and types)."""
        self.u, self._T = st["u"], st["T"]            # type: ignore[assignment]
        self.tick, self.i = st["tick"], st["i"]        # type: ignore[assignment]
        self._sent = OrderedDict((t, (u, T)) for t, u, T in st["sent"])  # type: ignore[attr-defined]

    @property
    def index(self) -> int:
        """0-based index of the element returned by the last step (-1 before any ACK)."""
        return -1 if self.tick < 0 else min(self.i - 2, self.N_B - 1)
