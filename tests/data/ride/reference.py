#!/usr/bin/env python3
"""Reference numbers for tests/ride_certify.rs from a second implementation.

The passive quarter car of sweeps/models/quarter-car.toml, its matrices
written out here by hand (not parsed from the TOML file), over the box of
tests/data/ride/quarter-car-box.toml (ks x [0.8, 1.25], cs x [0.6, 1.5],
ms x [0.8, 1.2]):

- "points": each output's rms at the nominal and at the box's 8 corners,
  from scipy's Lyapunov solver (A X + X A' + E E' = 0, rms = sqrt(c X c'));
- "sub_box_bound": for each output, the SDP bound of certify --ride on the
  sub-box SUB_BOX (the whole box has no common P: its SDP is infeasible),
  formulated independently in cvxpy and solved by Clarabel: min t s.t.
  [[A_v P + P A_v', E_v], [E_v', -1]] <= 0 and c_v P c_v' <= t at its 8
  vertices v; reported as sqrt(t). (States are scaled by sqrt(diag X) of the
  nominal, time by the scaled A's norm and the objective by its nominal
  value first; the bound does not change.)

- "whole_box_status": cvxpy's status of the same SDP on the whole box (its
  8 corners): "infeasible", no common P, so certify --ride must split it;
- "lqr_cost": the quarter car of sweeps/models/quarter-car-lqr.toml (actuator
  force u, weights Qy = diag(1, 1e4, 1e5) on the outputs, R = 1e-8): its LQR
  gain K at the nominal from scipy's Riccati solver (Q = C'QyC, N = C'QyD,
  R + D'QyD), then, with K held, the cost J = tr([I; K]' W [I; K] X) of the
  closed loop at the nominal and at the 8 corners of the same box.

    python3 -m venv /tmp/ride-py && /tmp/ride-py/bin/pip install numpy scipy cvxpy clarabel
    /tmp/ride-py/bin/python tests/data/ride/reference.py > tests/data/ride/reference.json
"""
import itertools
import json
import math

import cvxpy as cp
import numpy as np
import scipy.linalg

NOMINAL = dict(ms=250.0, mu=35.0, ks=16000.0, cs=1000.0, kt=160000.0, V=20.0,
               road_class=1.0, n0=0.1, nc=0.01)
BOX = dict(ks=(0.8, 1.25), cs=(0.6, 1.5), ms=(0.8, 1.2))
SUB_BOX = dict(ks=(15000.0, 17000.0), cs=(900.0, 1100.0), ms=(240.0, 260.0))
OUTPUTS = ["body_accel", "travel", "tyre_defl"]


def matrices(p):
    ms, mu, ks, cs, kt, V = p["ms"], p["mu"], p["ks"], p["cs"], p["kt"], p["V"]
    wc = 2 * math.pi * p["nc"] * V
    g = math.pi * p["n0"] * math.sqrt(2 * 16e-6 * 4 ** p["road_class"] * V)
    a = np.array([[0, 0, 1, -1, 0],
                  [0, 0, 0, 1, wc],
                  [-ks / ms, 0, -cs / ms, cs / ms, 0],
                  [ks / mu, -kt / mu, cs / mu, -cs / mu, 0],
                  [0, 0, 0, 0, -wc]], dtype=float)
    e = np.array([[0], [-g], [0], [0], [g]], dtype=float)
    c = np.array([[-ks / ms, 0, -cs / ms, cs / ms, 0],
                  [1, 0, 0, 0, 0],
                  [0, 1, 0, 0, 0]], dtype=float)
    return a, e, c


def rms(p):
    a, e, c = matrices(p)
    x = scipy.linalg.solve_continuous_lyapunov(a, -e @ e.T)
    return {name: math.sqrt(c[i] @ x @ c[i]) for i, name in enumerate(OUTPUTS)}


def corners():
    for f in itertools.product(*BOX.values()):
        p = dict(NOMINAL)
        for k, s in zip(BOX, f):
            p[k] = NOMINAL[k] * s
        yield p


def sub_box_vertices():
    for v in itertools.product(*SUB_BOX.values()):
        p = dict(NOMINAL)
        p.update(zip(SUB_BOX, v))
        yield p


def sub_box_bound(i, vertices=sub_box_vertices, status_only=False):
    a0, e0, _ = matrices(NOMINAL)
    x0 = scipy.linalg.solve_continuous_lyapunov(a0, -e0 @ e0.T)
    d = np.sqrt(np.diag(x0))
    dinv = np.diag(1 / d)
    alpha = np.linalg.norm(dinv @ a0 @ np.diag(d), 2)
    j0 = matrices(NOMINAL)[2][i] @ x0 @ matrices(NOMINAL)[2][i]
    n = 5
    pv = cp.Variable((n, n), symmetric=True)
    t = cp.Variable()
    cons = []
    for p in vertices():
        a, e, c = matrices(p)
        a, e, c = dinv @ a @ np.diag(d) / alpha, dinv @ e / math.sqrt(alpha), c @ np.diag(d)
        blk = cp.bmat([[a @ pv + pv @ a.T, e], [e.T, -np.ones((1, 1))]])
        cons.append(0.5 * (blk + blk.T) << 0)
        cons.append(c[i] @ pv @ c[i] / j0 <= t)
    prob = cp.Problem(cp.Minimize(t), cons)
    prob.solve(solver=cp.CLARABEL)
    if status_only:
        return prob.status
    assert prob.status == "optimal", prob.status
    return math.sqrt(t.value * j0)


def lqr_plant(p):
    a, e, c = matrices(p)
    b = np.array([[0], [0], [1 / p["ms"]], [-1 / p["mu"]], [0]])
    d = np.array([[1 / p["ms"]], [0], [0]])
    return a, b, e, c, d


def lqr_weights(p):
    a, b, e, c, d = lqr_plant(p)
    qy = np.diag([1.0, 1e4, 1e5])
    q, n, r = c.T @ qy @ c, c.T @ qy @ d, np.array([[1e-8]]) + d.T @ qy @ d
    return q, n, r


def lqr_cost(p, k):
    a, b, e, c, d = lqr_plant(p)
    q, n, r = lqr_weights(p)
    acl = a + b @ k
    x = scipy.linalg.solve_continuous_lyapunov(acl, -e @ e.T)
    ik = np.vstack([np.eye(5), k])
    w = np.block([[q, n], [n.T, r]])
    return float(np.trace(ik.T @ w @ ik @ x))


def lqr_costs():
    a, b, e, c, d = lqr_plant(NOMINAL)
    q, n, r = lqr_weights(NOMINAL)
    x = scipy.linalg.solve_continuous_are(a, b, q, r, s=n)
    k = -np.linalg.solve(r, b.T @ x + n.T)
    points = [dict(params={kk: NOMINAL[kk] for kk in BOX}, cost=lqr_cost(NOMINAL, k))]
    for p in corners():
        points.append(dict(params={kk: p[kk] for kk in BOX}, cost=lqr_cost(p, k)))
    return points


def main():
    points = [dict(params={k: NOMINAL[k] for k in BOX}, rms=rms(NOMINAL))]
    for p in corners():
        points.append(dict(params={k: p[k] for k in BOX}, rms=rms(p)))
    bound = {name: sub_box_bound(i) for i, name in enumerate(OUTPUTS)}
    whole = sub_box_bound(0, vertices=corners, status_only=True)
    print(json.dumps(dict(points=points, sub_box=SUB_BOX, sub_box_bound=bound,
                          whole_box_status=whole, lqr_cost=lqr_costs()), indent=1))


if __name__ == "__main__":
    main()
