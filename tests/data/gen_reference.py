#!/usr/bin/env python3
"""Independent reference transits for tests/reference.rs.

Integrates the prescribed-L1 dynamics with SciPy's solve_ivp (DOP853,
rtol 1e-12) using the *scalar* forms of f (physics.md sections 2.2 and 2.3,
the paper's eqs 32-34 and 42-44 as corrected there) and the explicit mass
matrix of section 2.1. tetherlab implements the vector form of section 2.4
instead, so agreement checks the algebra as well as the integration.

Writes tests/data/reference_<case>.csv (t_s, angles, rates, T_N) and, for
the sampled-profile case, the profile CSV it used. Run from the repo root:
    python3 tests/data/gen_reference.py
"""
import math
import pathlib

import numpy as np
from scipy.integrate import solve_ivp

from tss_model import mass_rows, nonlinear, parameters

HERE = pathlib.Path(__file__).resolve().parent
SAMPLES = 201

ORBIT, RIG = parameters()


def accel(p, x, prof):
    """thdd and T from rows 1-3 with L1, L1dot, L1ddot prescribed."""
    th1, th2, th1d, th2d, L1, L1d, L1dd = x
    M = np.array(mass_rows(p, th1, th2, L1, math))
    f = np.array(nonlinear(p, th1, th2, L1, th1d, th2d, L1d, math))
    qd = np.array([th1d, th2d, L1d])
    rhs = -f - p["c"] * M @ qd
    b = rhs[:2] - M[:2, 2] * L1dd
    thdd = np.linalg.solve(M[:2, :2], b)
    qdd = np.array([thdd[0], thdd[1], L1dd])
    T = -(M[2] @ qdd) + rhs[2]
    return thdd, T


def run(p, prof, tf, name):
    """prof(t) -> (L1, L1d, L1dd) inside [0, tf]. Starts from rest, th = 0."""
    def fun(t, y):
        L1, L1d, L1dd = prof(t)
        thdd, _ = accel(p, (y[0], y[1], y[2], y[3], L1, L1d, L1dd), prof)
        return [y[2], y[3], thdd[0], thdd[1]]

    n = 2 * math.pi / p["period"]
    t_eval = np.linspace(0.0, tf, SAMPLES)
    sol = solve_ivp(fun, (0.0, tf), [0.0, 0.0, 0.0, 0.0], method="DOP853", t_eval=t_eval,
                    rtol=1e-12, atol=[1e-14, 1e-14, 1e-14 * n, 1e-14 * n])
    assert sol.success, sol.message
    rows = []
    for k, t in enumerate(sol.t):
        y = sol.y[:, k]
        L1, L1d, L1dd = prof(t)
        _, T = accel(p, (y[0], y[1], y[2], y[3], L1, L1d, L1dd), prof)
        rows.append((t, y[0], y[1], y[2], y[3], T))
    path = HERE / f"reference_{name}.csv"
    with path.open("w") as fh:
        fh.write("t_s,theta1_rad,theta2_rad,theta1dot_radps,theta2dot_radps,T_N\n")
        for r in rows:
            fh.write(",".join(repr(float(v)) for v in r) + "\n")
    print(f"wrote {path} ({len(rows)} rows, nfev {sol.nfev})")


def constant(p, direction, tf_orbits):
    tf = tf_orbits * p["period"]
    a, b = (p["e"], p["L"] - p["e"]) if direction == "descent" else (p["L"] - p["e"], p["e"])
    v = (b - a) / tf
    return (lambda t: (a + v * t, v, 0.0)), tf


def ramped(p, direction, tf_orbits, peak):
    """The reel's constant speed: raised-cosine ramps of peak acceleration
    `peak` up from rest and back to rest at tf, the same distance in the same
    time (README, `simulate --profile constant`)."""
    tf = tf_orbits * p["period"]
    a, b = (p["e"], p["L"] - p["e"]) if direction == "descent" else (p["L"] - p["e"], p["e"])
    D, s = abs(b - a), math.copysign(1.0, b - a)
    v = (tf - math.sqrt(tf * tf - 8 * D / peak)) * peak / 4
    tau = 2 * v / peak
    w = 2 * math.pi / tau

    def ramp(u):
        return (peak / 2 * (u * u / 2 + (math.cos(w * u) - 1) / w**2),
                peak / 2 * (u - math.sin(w * u) / w),
                peak / 2 * (1 - math.cos(w * u)))

    def prof(t):
        if t < tau:
            x, vel, acc = ramp(t)
        elif t <= tf - tau:
            x, vel, acc = v * (t - tau / 2), v, 0.0
        else:
            x, vel, acc = ramp(tf - t)
            x, acc = D - x, -acc
        return a + s * x, s * vel, s * acc

    return prof, tf


def cubic(p, direction, tf_orbits, name):
    """Rest-to-rest cubic, also written as a profile CSV for `--profile FILE`."""
    tf = tf_orbits * p["period"]
    a, b = (p["e"], p["L"] - p["e"]) if direction == "descent" else (p["L"] - p["e"], p["e"])
    D = b - a

    def prof(t):
        s = t / tf
        return a + D * (3 * s**2 - 2 * s**3), D * 6 * (s - s**2) / tf, D * 6 * (1 - 2 * s) / tf**2

    path = HERE / f"profile_{name}.csv"
    with path.open("w") as fh:
        fh.write("t_s,L1_m,L1dot_mps,L1ddot_mps2\n")
        for t in np.linspace(0.0, tf, 51):
            fh.write(",".join(repr(float(v)) for v in (t, *prof(t))) + "\n")
    print(f"wrote {path}")
    return prof, tf


if __name__ == "__main__":
    for p, direction, tf_orbits in [(ORBIT, "descent", 0.8), (ORBIT, "ascent", 0.6), (RIG, "descent", 0.8), (RIG, "ascent", 1.0)]:
        prof, tf = constant(p, direction, tf_orbits)
        run(p, prof, tf, f"{p['kind']}_{direction}_constant")
    prof, tf = ramped(RIG, "descent", 0.8, 1.0)
    run(RIG, prof, tf, "rig_descent_ramped")
    for p, direction, tf_orbits in [(RIG, "ascent", 1.0), (ORBIT, "descent", 0.6)]:
        name = f"{p['kind']}_{direction}_cubic"
        prof, tf = cubic(p, direction, tf_orbits, name)
        run(p, prof, tf, name)
