"""Scalar equations of motion of physics.md sections 2.1-2.3 (the paper's eqs 26-34 and
42-44 as corrected there), written once for both the SciPy reference (tests/data/gen_reference.py,
with `math`) and the CasADi comparison (bench/casadi_compare.py, with `casadi`): pass the module
whose sin, cos and sqrt to use as `m`.
"""
import math


def parameters():
    """The paper's orbit and rig (physics.md section 8), as plain dicts."""
    orbit = dict(kind="orbit", mu=3.98613e14, R=6.6e6, L=1.0e5, m1=1000.0, m2=1000.0, e=1.0e4, c=0.0)
    orbit["Omega"] = math.sqrt(orbit["mu"] / orbit["R"] ** 3)
    orbit["period"] = 2 * math.pi / orbit["Omega"]
    phi = math.radians(12.0)
    rig = dict(kind="rig", m1=0.09, m2=0.09, L=0.40, e=0.04, R=0.70, omega=math.pi / 3, g=9.8, phi=phi)
    rig["c"] = 2 * 0.0197 * math.sqrt(rig["g"] * math.sin(phi) / rig["L"])
    rig["period"] = 2 * math.pi / rig["omega"]
    return orbit, rig


def mass_rows(p, th1, th2, L1, m):
    """Rows of M(q) as nested lists."""
    m1, m2, L = p["m1"], p["m2"], p["L"]
    L2 = L - L1
    s12, c12 = m.sin(th1 - th2), m.cos(th1 - th2)
    return [
        [(m1 + m2) * L1**2, m2 * L1 * L2 * c12, m2 * L1 * s12],
        [m2 * L1 * L2 * c12, m2 * L2**2, m2 * L2 * s12],
        [m2 * L1 * s12, m2 * L2 * s12, m1 + 2 * m2 * (1 - c12)],
    ]


def nonlinear(p, th1, th2, L1, th1d, th2d, L1d, m):
    """f(q, qdot) = [f1, f2, f3] of the orbit (2.2) or the rig (2.3)."""
    return (f_orbit if p["kind"] == "orbit" else f_rig)(p, th1, th2, L1, th1d, th2d, L1d, m)


def f_orbit(p, th1, th2, L1, th1d, th2d, L1d, m):
    mu, R, L, m1, m2, Om = p["mu"], p["R"], p["L"], p["m1"], p["m2"], p["Omega"]
    L2 = L - L1
    s1, c1, s2, c2 = m.sin(th1), m.cos(th1), m.sin(th2), m.cos(th2)
    s12, c12 = m.sin(th1 - th2), m.cos(th1 - th2)
    a1, a2 = Om + th1d, Om + th2d
    rho1 = m.sqrt((R - L1 * c1) ** 2 + (L1 * s1) ** 2)
    rho2 = m.sqrt((R - L1 * c1 - L2 * c2) ** 2 + (L1 * s1 + L2 * s2) ** 2)
    k1, k2 = mu / rho1**3, mu / rho2**3
    f1 = (k1 * m1 * R * L1 * s1 + k2 * m2 * L1 * (R * s1 - L2 * s12)
          - (m1 + m2) * R * L1 * Om**2 * s1 + m2 * L1 * L2 * a2**2 * s12
          + 2 * (m1 + m2) * L1 * L1d * a1 - 2 * m2 * L1 * L1d * a2 * c12)
    f2 = (k2 * m2 * L2 * (R * s2 + L1 * s12)
          - m2 * L2 * R * Om**2 * s2 - m2 * L1 * L2 * a1**2 * s12
          - 2 * m2 * L2 * L1d * Om + 2 * m2 * L2 * L1d * a1 * c12 - 2 * m2 * L2 * L1d * th2d)
    f3 = (k1 * m1 * (L1 - R * c1) + k2 * m2 * (R * (c2 - c1) + (2 * L1 - L) * (1 - c12))
          + 2 * m2 * L1d * (th1d - th2d) * s12
          - m1 * L1 * a1**2 - m2 * L1 * a1**2 * (1 - c12) + m2 * L2 * a2**2 * (1 - c12)
          + (m1 + m2) * R * Om**2 * c1 - m2 * R * Om**2 * c2)
    return [f1, f2, f3]


def f_rig(p, th1, th2, L1, th1d, th2d, L1d, m):
    R, L, m1, m2, w, phi = p["R"], p["L"], p["m1"], p["m2"], p["omega"], p["phi"]
    L2 = L - L1
    G = p["g"] * math.sin(phi)
    W = w * math.cos(phi)
    Wc2, Ws2 = (w * math.cos(phi)) ** 2, (w * math.sin(phi)) ** 2
    s1, c1, s2, c2 = m.sin(th1), m.cos(th1), m.sin(th2), m.cos(th2)
    s12, c12 = m.sin(th1 - th2), m.cos(th1 - th2)
    a1, a2 = W + th1d, W + th2d
    f1 = ((m1 + m2) * G * L1 * s1 - (m1 + m2) * R * L1 * Wc2 * s1 + m2 * L1 * L2 * a2**2 * s12
          + 2 * (m1 + m2) * L1 * L1d * a1 - 2 * m2 * L1 * L1d * a2 * c12
          - (m1 + m2) * L1**2 * Ws2 * c1 * s1 - m2 * L1 * L2 * Ws2 * c1 * s2)
    f2 = (m2 * L2 * G * s2 - m2 * L2 * R * Wc2 * s2 - m2 * L1 * L2 * a1**2 * s12
          - 2 * m2 * L2 * L1d * W + 2 * m2 * L2 * L1d * a1 * c12 - 2 * m2 * L2 * L1d * th2d
          - m2 * L1 * L2 * Ws2 * s1 * c2 - m2 * L2**2 * Ws2 * s2 * c2)
    f3 = (-(m1 + m2) * G * c1 + m2 * G * c2
          - m1 * L1 * a1**2 - m2 * L1 * a1**2 * (1 - c12) + m2 * L2 * a2**2 * (1 - c12)
          + (m1 + m2) * R * Wc2 * c1 - m2 * R * Wc2 * c2
          + 2 * m2 * L1d * (th1d - th2d) * s12
          - (m1 + m2) * L1 * Ws2 * s1**2 + m2 * L2 * Ws2 * s2**2 + m2 * (L1 - L2) * Ws2 * s1 * s2)
    return [f1, f2, f3]
