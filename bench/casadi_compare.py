#!/usr/bin/env python3
"""Side-by-side: `tetherlab plan` against CasADi + IPOPT on the same discretisation.

Both solve the paper variant of the optimal transit (physics.md section 11) with the
control L1ddot piecewise linear on the grid tetherlab ended on (intervals and substeps are
read from its profile.json), the state integrated by the same fixed-step DOP853 8th-order
formula (SciPy's coefficient table), the same orbit-equivalent weights and the same exact
integral of u^2. CasADi builds the map symbolically (single shooting) and IPOPT solves it
with exact second derivatives, from the same rest-to-rest cubic guess.

Optional, not needed by the tests:  pip install casadi
Run from the repo root after `cargo build --release`:
    python3 bench/casadi_compare.py [--model orbit|rig] [--direction descent|ascent] [--tf-orbits 0.8]
Prints J of both, their relative difference, and the wall-time ratio IPOPT / tetherlab.
"""
import argparse
import json
import math
import pathlib
import subprocess
import tempfile
import time

import sys

import casadi as ca
from scipy.integrate._ivp import dop853_coefficients as dop

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "data"))
from tss_model import mass_rows, nonlinear, parameters  # noqa: E402  (the same equations as the SciPy reference)

ORBIT, RIG = parameters()


def accel(p, x, u):
    """th1dd, th2dd (symbolic) from rows 1-2 of M qdd + f = [0,0,-T] - c M qd (physics.md 2-3)."""
    th1, th2, th1d, th2d, L1, L1d = [x[i] for i in range(6)]
    M = mass_rows(p, th1, th2, L1, ca)
    f1, f2, _ = nonlinear(p, th1, th2, L1, th1d, th2d, L1d, ca)
    c = p["c"]
    b1 = -f1 - M[0][2] * u - c * (M[0][0] * th1d + M[0][1] * th2d + M[0][2] * L1d)
    b2 = -f2 - M[1][2] * u - c * (M[1][0] * th1d + M[1][1] * th2d + M[1][2] * L1d)
    D = M[0][0] * M[1][1] - M[0][1] ** 2
    return (M[1][1] * b1 - M[0][1] * b2) / D, (M[0][0] * b2 - M[0][1] * b1) / D


def rhs(p, x, u):
    th1dd, th2dd = accel(p, x, u)
    return ca.vertcat(x[2], x[3], th1dd, th2dd, x[5], u)


def solve_ipopt(p, direction, tf, intervals, substeps):
    a, b = (p["e"], p["L"] - p["e"]) if direction == "descent" else (p["L"] - p["e"], p["e"])
    kt, kl = (1.0, 1.0) if p["kind"] == "orbit" else (ORBIT["period"] / p["period"], ORBIT["L"] / p["L"])
    w = [25.0, 25.0, 2.5e6 / kt**2, 2.5e6 / kt**2]
    hard = [True, False, True, False] if direction == "descent" else [False, True, False, True]
    D = abs(b - a)
    u_ref = D / tf**2
    h = tf / intervals
    hs = h / substeps
    A, B, C = dop.A, dop.B, dop.C
    U = ca.SX.sym("p", intervals + 1)  # scaled controls, u = u_ref p
    x = ca.DM([0, 0, 0, 0, a, 0])
    for k in range(intervals):
        for m in range(substeps):
            s0 = m / substeps
            K = []
            for st in range(12):
                xs = x
                for j in range(st):
                    if A[st][j] != 0.0:
                        xs = xs + hs * A[st][j] * K[j]
                s = s0 + C[st] / substeps
                us = u_ref * ((1 - s) * U[k] + s * U[k + 1])
                K.append(rhs(p, xs, us))
            x = x + hs * sum(B[st] * K[st] for st in range(12) if B[st] != 0.0)
    uu = u_ref * U
    j_ctrl = (kl**2 / kt**3) * h / 3 * ca.sum1(uu[:-1] ** 2 + uu[:-1] * uu[1:] + uu[1:] ** 2)
    j_term = sum(w[i] * x[i] ** 2 for i in range(4) if not hard[i])
    n = 2 * math.pi / p["period"]
    g = [(x[4] - b) / D, x[5] * tf / D] + [x[i] * (1.0 if i < 2 else 1.0 / n) for i in range(4) if hard[i]]
    nlp = {"x": U, "f": j_term + j_ctrl, "g": ca.vertcat(*g)}
    t0 = time.perf_counter()
    solver = ca.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-10})
    t_build = time.perf_counter() - t0
    sign = 1.0 if direction == "descent" else -1.0
    guess = [sign * 6.0 * (1 - 2 * k / intervals) for k in range(intervals + 1)]
    t0 = time.perf_counter()
    sol = solver(x0=guess, lbg=0, ubg=0)
    t_solve = time.perf_counter() - t0
    status = solver.stats()["return_status"]
    return float(sol["f"]), t_solve, t_build, status


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="orbit", choices=["orbit", "rig"])
    ap.add_argument("--direction", default="descent", choices=["descent", "ascent"])
    ap.add_argument("--tf-orbits", type=float, default=0.8)
    args = ap.parse_args()
    p = ORBIT if args.model == "orbit" else RIG
    exe = ROOT / "target" / "release" / "tetherlab"
    with tempfile.TemporaryDirectory() as d:
        out = pathlib.Path(d) / "profile.csv"
        runs = []
        for _ in range(5):
            r = subprocess.run([str(exe), "plan", "--model", args.model, "--direction", args.direction,
                                "--tf-orbits", str(args.tf_orbits), "--out", str(out), "--json"],
                               check=True, capture_output=True, text=True)
            runs.append(json.loads(r.stdout))
    ours = min(runs, key=lambda r: r["wall_s"])
    tf = args.tf_orbits * p["period"]
    j_ipopt, t_ipopt, t_build, status = solve_ipopt(p, args.direction, tf, ours["intervals"], ours["substeps"])
    print(f"case: {args.model} {args.direction} tf = {args.tf_orbits} orbits, "
          f"{ours['intervals']} intervals x {ours['substeps']} substeps")
    print(f"tetherlab: J = {ours['J']:.10f}, wall {ours['wall_s'] * 1e3:.1f} ms (best of 5, grid refinement from 25 included)")
    print(f"IPOPT:     J = {j_ipopt:.10f}, solve {t_ipopt * 1e3:.1f} ms (+ {t_build * 1e3:.0f} ms to build), status {status}")
    print(f"relative J difference (tetherlab - IPOPT) / IPOPT: {(ours['J'] - j_ipopt) / j_ipopt:+.2e}")
    print(f"time ratio IPOPT / tetherlab: {t_ipopt / ours['wall_s']:.2f}")


if __name__ == "__main__":
    main()
