"""``cloudwing trim``: the trim table against UMN and the paper, and the linear models."""

from __future__ import annotations

import argparse
import json

import numpy as np

from cloudwing.common.airframe import load_airframe
from cloudwing.common.linearisation import linearise
from cloudwing.common.trim import solve_trim


def run(args: argparse.Namespace) -> int:
    af = load_airframe(args.airframe)
    trim = solve_trim(af, airspeed_m_s=args.airspeed_mps, altitude_m=args.altitude_m,
                      gamma_rad=args.gamma_rad)
    lon, lat = linearise(af, trim, Ts_s=args.ts_s, altitude_form=args.altitude_form)
    if args.json:
        out = {**trim.as_dict(), "Ts_s": args.ts_s, "altitude_form": args.altitude_form,
               "lon_states": list(lon.state_names), "lat_states": list(lat.state_names),
               "A_lon": lon.A.tolist(), "B_lon": lon.B.tolist(), "C_lon": lon.C.tolist(),
               "A_lat": lat.A.tolist(), "B_lat": lat.B.tolist(), "C_lat": lat.C.tolist()}
        print(json.dumps(out))
        return 0
    print(f"Trim of {af.name}")
    print(f"  at {args.airspeed_mps:g} m/s, gamma {args.gamma_rad:g} rad, {args.altitude_m:g} m, "
          f"psi held at {trim.psi_rad:.4f} rad; residual {trim.residual_norm:.1e}")
    print(f"  {'variable':<14}{'cloudwing':>14}{'UMN saved':>14}{'paper':>12}{'rel.err UMN':>13}")
    for key in ("theta_rad", "elevator_rad", "throttle_nd", "aileron_rad", "rudder_rad",
                "phi_rad", "alpha_rad", "omega_prop_rad_s"):
        mine = trim.as_dict()[key]
        umn = af.trim_umn.get(key)
        pap = af.trim_paper.get(key)
        rel = f"{abs(mine - umn) / abs(umn) * 100:.3f} %" if umn else ""
        print(f"  {key:<14}{mine:>14.6g}{umn if umn is not None else '':>14.6g}"
              if umn is not None else f"  {key:<14}{mine:>14.6g}{'':>14}", end="")
        print(f"{pap if pap is not None else '':>12}{rel:>13}")
    np.set_printoptions(precision=4, suppress=False, linewidth=120)
    for name, mdl in (("longitudinal", lon), ("lateral", lat)):
        print(f"\n{name} (Ts = {mdl.Ts_s} s, ZOH; states {', '.join(mdl.state_names)}; "
              f"inputs {', '.join(mdl.input_names)})")
        print("A =\n" + str(mdl.A))
        print("B =\n" + str(mdl.B))
        print("C =\n" + str(mdl.C))
    return 0
