"""Reference data for tests/design_robust.rs: the guaranteed-cost (H2) state
feedback LMI of the quarter car with its [lqr] weights over a (ks, cs) box,
solved by cvxpy (Clarabel), written independently of ridesweep: the matrices
typed from sweeps/models/quarter-car-lqr.toml, a scaling of our own (states by
the nominal LQR design's rms, time by the norm of the scaled closed loop,
the input by a fixed 1e4 N), and the LQR gain of the one-point box by
scipy's CARE solver.

Run: /tmp/venv-design/bin/python tests/data/design_robust/lmi_reference.py
(numpy, scipy, cvxpy 1.9 with clarabel) > tests/data/design_robust/lmi_reference.json
"""
import itertools
import json
import math

import cvxpy as cp
import numpy as np
import scipy.linalg as sla

P = dict(ms=250.0, mu=35.0, ks=16000.0, cs=1000.0, kt=160000.0, V=20.0,
         road_class=1.0, n0=0.1, nc=0.01)
Q_ACCEL, Q_TRAVEL, Q_TYRE, R_FORCE = 1.0, 1.0e4, 1.0e5, 1.0e-8
BOX = {"ks": (0.7, 1.3), "cs": (0.7, 1.3)}  # scale factors on the nominal


def plant(ks, cs):
    ms, mu, kt, V, nc, n0 = P["ms"], P["mu"], P["kt"], P["V"], P["nc"], P["n0"]
    f = 2 * math.pi * nc * V
    g = math.pi * n0 * math.sqrt(2 * 16e-6 * 4 ** P["road_class"] * V)
    A = np.array([[0, 0, 1, -1, 0],
                  [0, 0, 0, 1, f],
                  [-ks / ms, 0, -cs / ms, cs / ms, 0],
                  [ks / mu, -kt / mu, cs / mu, -cs / mu, 0],
                  [0, 0, 0, 0, -f]], dtype=float)
    B = np.array([[0], [0], [1 / ms], [-1 / mu], [0]])
    E = np.array([[0], [-g], [0], [0], [g]])
    C = np.array([[-ks / ms, 0, -cs / ms, cs / ms, 0],
                  [1, 0, 0, 0, 0],
                  [0, 1, 0, 0, 0]], dtype=float)
    D = np.array([[1 / ms], [0], [0]])
    return A, B, E, C, D


def cost_factor(C, D):
    """z = Cz x + Dz u with E[z'z] = E[u' R u + y' Qy y], y = C x + D u."""
    qy = np.sqrt([Q_ACCEL, Q_TRAVEL, Q_TYRE])
    Cz = np.vstack([np.zeros((1, 5)), qy[:, None] * C])
    Dz = np.vstack([[[math.sqrt(R_FORCE)]], qy[:, None] * D])
    return Cz, Dz


def lqr(A, B, C, D):
    Q = C.T @ np.diag([Q_ACCEL, Q_TRAVEL, Q_TYRE]) @ C
    R = np.array([[R_FORCE]]) + D.T @ np.diag([Q_ACCEL, Q_TRAVEL, Q_TYRE]) @ D
    N = C.T @ np.diag([Q_ACCEL, Q_TRAVEL, Q_TYRE]) @ D
    X = sla.solve_continuous_are(A, B, Q, R, s=N)
    return -np.linalg.solve(R, B.T @ X + N.T)


def closed_cost(K, A, B, E, C, D):
    Cz, Dz = cost_factor(C, D)
    Acl = A + B @ K
    X = sla.solve_continuous_lyapunov(Acl, -E @ E.T)
    Czc = Cz + Dz @ K
    return float(np.trace(Czc @ X @ Czc.T))


def lmi(vertices, k_nominal, nominal_plant):
    A0, B0, E0, C0, D0 = nominal_plant
    X0 = sla.solve_continuous_lyapunov(A0 + B0 @ k_nominal, -E0 @ E0.T)
    S = np.diag(np.sqrt(np.diag(X0)))
    Si = np.linalg.inv(S)
    c = np.linalg.norm(Si @ (A0 + B0 @ k_nominal) @ S)
    kappa = 1e4
    j0 = closed_cost(k_nominal, *nominal_plant)
    n = 5
    Yt = cp.Variable((n, n), symmetric=True)
    Wt = cp.Variable((1, n))
    t = cp.Variable()
    cons = []
    for (A, B, E, C, D) in vertices:
        Cz, Dz = cost_factor(C, D)
        At, Bt, Et = Si @ A @ S / c, Si @ B * kappa / c, Si @ E / math.sqrt(c)
        Czt, Dzt = Cz @ S / math.sqrt(j0), Dz * kappa / math.sqrt(j0)
        M = At @ Yt + Bt @ Wt
        cons.append(cp.bmat([[M + M.T, Et], [Et.T, -np.eye(1)]]) << 0)
        Z = cp.Variable((Cz.shape[0], Cz.shape[0]), symmetric=True)
        G = Czt @ Yt + Dzt @ Wt
        cons.append(cp.bmat([[Z, G], [G.T, Yt]]) >> 0)
        cons.append(cp.trace(Z) <= t)
    prob = cp.Problem(cp.Minimize(t), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-9, tol_gap_rel=1e-9, tol_feas=1e-9)
    K = kappa * Wt.value @ np.linalg.inv(Yt.value) @ Si
    return prob.status, float(t.value) * j0, K


def main():
    nominal = plant(P["ks"], P["cs"])
    k_lqr = lqr(*[nominal[i] for i in (0, 1, 3, 4)])
    corners = [plant(P["ks"] * a, P["cs"] * b)
               for a, b in itertools.product(BOX["ks"], BOX["cs"])]
    status, bound, K = lmi(corners, k_lqr, nominal)
    status1, bound1, K1 = lmi([nominal], k_lqr, nominal)
    out = {
        "model": "sweeps/models/quarter-car-lqr.toml",
        "box": {k: [P[k] * lo, P[k] * hi] for k, (lo, hi) in BOX.items()},
        "lmi": {"status": status, "lmi_bound": bound, "gain": K.tolist(),
                "corner_costs": [closed_cost(K, *v) for v in corners]},
        "one_point": {"status": status1, "lmi_bound": bound1, "gain": K1.tolist(),
                      "lqr_gain": k_lqr.tolist(),
                      "lqr_cost": closed_cost(k_lqr, *nominal)},
        "solver": f"cvxpy {cp.__version__} with CLARABEL",
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
