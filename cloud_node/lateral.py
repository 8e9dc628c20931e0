"""The lateral loop placed onboard (``lateral.placement = "onboard"``, issue #14).

The paper omits its lateral controller.  By default cloudwing flies it in the Cloud, in
the same lossy packets as the elevator; a real UAV would rather keep its roll loop
local.  This is that placement: the Cloud's own lateral loop, stepped by the UAV every
tick with nothing lost.  The same lateral KFLN (corrected with y(k) every tick, mu = 1,
and predicted with the input the actuators really applied), the same disturbance term
of eq. (8), the same heading PID and the same lateral MPC (or the LQG baselines' lateral
LQ), all from the same :class:`CloudDesign`: with no packet lost, it computes exactly
what the Cloud's lateral branch computes (tested).

It lives with the Cloud's controllers because it *is* them; the UAV front-end receives
it from whoever composes the nodes (``deploy``), which keeps ``uav_node`` free of
``cloud_node``.
"""

from __future__ import annotations

import numpy as np

from cloudwing.cloud_node.design import (
    CloudDesign,
    heading_ref_rad,
    lat_kfln,
    lat_mpc,
    lq_lat,
    outer_pid,
)
from cloudwing.cloud_node.pid import PidState
from cloudwing.common.angles import wrap_angle
from cloudwing.common.flight_model import AIL, THR
from cloudwing.common.linearisation import LAT_PHI
from cloudwing.common.measurement import Y_P, Y_PHI, Y_PSI, Y_R
from cloudwing.common.scenario import Scenario


class OnboardLateral:
    """Aileron and rudder of one tick from y(k) and the input applied at k-1."""

    def __init__(self, d: CloudDesign, sc: Scenario) -> None:
        Ts = sc.flight.Ts_s
        self.kf = lat_kfln(d, sc.kfln)
        self.s = self.kf.initial()
        self.started = False
        self.pid = outer_pid(sc.outer.heading, Ts)
        self.ps = PidState()
        self.psi_ref = heading_ref_rad(d, sc)
        self.u0 = d.u0.copy()
        self.phi0 = d.trim.phi_rad
        self.u_min, self.u_max = d.u_min_rad, d.u_max_rad
        self.mpc = lat_mpc(d, sc.mpc) if d.loss.law == "mpc" else None
        self.lq = (lq_lat(d, sc.lqg, d.rho_lat) if self.mpc is None and d.rho_lat is not None
                   else None)
        if self.mpc is None and self.lq is None:
            raise ValueError("the design has no lateral law to fly onboard")
        self.use_d = sc.mpc.disturbance_term
        self._y, self._r, self._d, self._zero = np.zeros(3), np.zeros(2), np.zeros(2), \
            np.zeros(2)

    def command(self, y: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        """Absolute (aileron, rudder) for this tick; ``u_applied`` is the whole input
        vector the actuators applied last tick (u_KF of the prediction, u(k-1) of eq. (5))."""
        du_prev = u_applied - self.u0
        if self.started:                                  # eq. (11) from k-1, as on_ack
            self.s = self.kf.predict(self.s, du_prev[AIL:THR])
        self.started = True
        phi = y[Y_PHI] - self.phi0                        # eq. (12) with mu = 1, as _correct
        yl = self._y
        yl[0], yl[1], yl[2] = y[Y_P], y[Y_R], phi
        self._d[0] = phi - self.s.x[LAT_PHI]
        self.s = self.kf.correct(self.s, yl, 1)
        psi = y[Y_PSI]
        r = self._r
        self.ps, r[0] = self.pid.step(self.ps, wrap_angle(self.psi_ref - psi), psi)
        if self.mpc is not None:
            du = self.mpc.solve(self.s.x, du_prev[AIL:THR], r,
                                self._d if self.use_d else self._zero).u_seq[0]
            return self.u0[AIL:THR] + du
        u = self.u0[AIL:THR] + self.lq.control(self.s.x, r)   # type: ignore[union-attr]
        return np.clip(u, self.u_min, self.u_max)           # the servo saturates
