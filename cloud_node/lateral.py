"""The lateral loop placed onboard (``lateral.placement = "onboard"``, issue #14).

The paper omits its lateral controller.  By default cloudwing flies it in the Cloud, in
the same lossy packets as the elevator; a real UAV would rather keep its roll loop
local.  This is that placement: the Cloud's own lateral loop (heading PID -> lateral MPC,
or the lateral LQ of the LQG baselines, from the same :class:`CloudDesign`) stepped by
the UAV every tick from its own sensors, so no packet loss reaches it.  Its state is the
measured (v, p, r, phi) about trim: onboard nothing is missing, so there is nothing for a
KFLN to bridge, and the disturbance term of eq. (8) is zero.

It lives with the Cloud's controllers because it *is* them; the UAV front-end receives
it from whoever composes the nodes (``deploy``), which keeps ``uav_node`` free of
``cloud_node``.
"""

from __future__ import annotations

import math

import numpy as np

from cloud_node.design import CloudDesign, lat_mpc, lq_lat, outer_pid
from cloud_node.pid import PidState
from common.angles import wrap_angle
from common.flight_model import AIL, THR
from common.measurement import Y_P, Y_PHI, Y_PSI, Y_R, Y_V
from common.scenario import Scenario


class OnboardLateral:
    """Aileron and rudder of one tick from y(k) and the lateral input applied at k-1."""

    def __init__(self, d: CloudDesign, sc: Scenario) -> None:
        Ts = sc.flight.Ts_s
        self.pid = outer_pid(sc.outer.heading, Ts)
        self.ps = PidState()
        self.psi_ref = (d.trim.psi_rad if sc.reference.heading_deg is None
                        else math.radians(sc.reference.heading_deg))
        self.u0 = d.u0[AIL:THR].copy()
        self.v0, self.phi0 = float(d.lat.x0[0]), d.trim.phi_rad
        self.u_min, self.u_max = d.u_min_rad, d.u_max_rad
        self.mpc = lat_mpc(d, sc.mpc) if d.loss.law == "mpc" else None
        self.lq = (lq_lat(d, sc.lqg, d.rho_lat) if self.mpc is None and d.rho_lat is not None
                   else None)
        if self.mpc is None and self.lq is None:
            raise ValueError("the design has no lateral law to fly onboard")
        self._x, self._r, self._d = np.zeros(4), np.zeros(2), np.zeros(2)

    def command(self, y: np.ndarray, u_applied: np.ndarray) -> np.ndarray:
        """Absolute (aileron, rudder) for this tick; ``u_applied`` is the whole input
        vector the actuators applied last tick (the MPC's u(k-1), eq. (5))."""
        x, r = self._x, self._r
        x[0], x[1], x[2], x[3] = y[Y_V] - self.v0, y[Y_P], y[Y_R], y[Y_PHI] - self.phi0
        psi = float(y[Y_PSI])
        self.ps, r[0] = self.pid.step(self.ps, wrap_angle(self.psi_ref - psi), psi)
        if self.mpc is not None:
            du = self.mpc.solve(x, u_applied[AIL:THR] - self.u0, r, self._d).u_seq[0]
        else:
            du = self.lq.control(x, r)                            # type: ignore[union-attr]
        return np.clip(self.u0 + du, self.u_min, self.u_max)
