#!/usr/bin/env python3
"""Reference numbers for tests/models.rs from a second implementation.

python-control (lqr, lyap) and numpy/scipy compute, for the shipped model
files, the closed-loop eigenvalues, the LQR gain (with the cross term
N = C' Qy D of output weights) and the rms of every output, from matrices
written out here by hand (not parsed from the TOML files). It also writes
continuous Riccati benchmark problems whose exact solution X is known in
closed form (CAREX, Abels & Benner 1999, Example 1.1; scalar families over
twelve decades of scaling, with and without a cross term).

    python3 -m venv /tmp/pyctl && /tmp/pyctl/bin/pip install control scipy numpy
    /tmp/pyctl/bin/python tests/data/model_reference.py > tests/data/model_reference.json
"""
import json
import math

import control
import numpy as np
import scipy

PI = math.pi


def quarter_car(active):
    ms, mu, ks, cs, kt, V, road_class, n0, nc = 250.0, 35.0, 16000.0, 1000.0, 160000.0, 20.0, 1.0, 0.1, 0.01
    a = 2 * PI * nc * V
    g = PI * n0 * math.sqrt(2 * 16e-6 * 4**road_class * V)
    A = np.array([
        [0, 0, 1, -1, 0],
        [0, 0, 0, 1, a],
        [-ks / ms, 0, -cs / ms, cs / ms, 0],
        [ks / mu, -kt / mu, cs / mu, -cs / mu, 0],
        [0, 0, 0, 0, -a],
    ])
    E = np.array([[0], [-g], [0], [0], [g]])
    C = np.array([[-ks / ms, 0, -cs / ms, cs / ms, 0], [1, 0, 0, 0, 0], [0, 1, 0, 0, 0]])
    if not active:
        return A, E, C, None
    B = np.array([[0], [0], [1 / ms], [-1 / mu], [0]])
    D = np.array([[1 / ms], [0], [0]])
    Qy = np.diag([1.0, 1.0e4, 1.0e5])
    R = np.array([[1.0e-8]])
    Q = C.T @ Qy @ C
    N = C.T @ Qy @ D
    R = R + D.T @ Qy @ D
    K_pc, _, _ = control.lqr(A, B, Q, R, N)  # u = -K_pc x
    K = -np.asarray(K_pc)
    return A + B @ K, E, C + D @ K, K


def model_case(file, active):
    A, E, C, K = quarter_car(active)
    P = control.lyap(A, E @ E.T)
    rms = np.sqrt(np.diag(C @ P @ C.T))
    ev = np.linalg.eigvals(A)
    ev = sorted(ev, key=lambda z: (z.real, z.imag))
    out = {
        "file": file,
        "eigenvalues": [[z.real, z.imag] for z in ev],
        "rms": {name: float(v) for name, v in zip(["body_accel", "travel", "tyre_defl"], rms)},
    }
    if K is not None:
        out["gains"] = K.tolist()
    return out


def carex():
    cases = []
    # CAREX Example 1.1: X = [[2, 1], [1, 2]].
    cases.append({
        "name": "CAREX 1.1",
        "A": [[0, 1], [0, 0]], "B": [[0], [1]], "Q": [[1, 0], [0, 2]], "R": [[1]], "N": [[0], [0]],
        "X": [[2, 1], [1, 2]],
    })
    # Scalar: 2 a x - (b^2/r) x^2 + q = 0, x = r (a + sqrt(a^2 + b^2 q / r)) / b^2,
    # written as r q / (r (sqrt(a^2 + b^2 q/r) - a)) to avoid cancellation for a < 0.
    for s in [1e-6, 1e-3, 1.0, 1e3, 1e6]:
        for a in [-s, s]:
            b, q, r = 1.0, s * s, 1.0
            root = math.sqrt(a * a + b * b * q / r)
            x = q / (root - a) if a < 0 else r * (a + root) / (b * b)
            cases.append({
                "name": f"scalar a={a:g}",
                "A": [[a]], "B": [[b]], "Q": [[q]], "R": [[r]], "N": [[0.0]], "X": [[x]],
            })
    # Scalar with a cross term: reduced a~ = a - b n / r, q~ = q - n^2 / r.
    for (a, b, q, r, n) in [(1.0, 2.0, 3.0, 0.5, 0.4), (-2.0, 0.1, 1e4, 1e-2, 5.0)]:
        at, qt = a - b * n / r, q - n * n / r
        root = math.sqrt(at * at + b * b * qt / r)
        x = r * (at + root) / (b * b)
        cases.append({
            "name": f"scalar cross a={a:g} n={n:g}",
            "A": [[a]], "B": [[b]], "Q": [[q]], "R": [[r]], "N": [[n]], "X": [[x]],
        })
    # Block diagonal of the above, badly scaled against each other (1e-3 and 1e3).
    cases.append({
        "name": "diagonal 1e-3 / 1e3",
        "A": [[-1e-3, 0], [0, 1e3]], "B": [[1, 0], [0, 1]], "Q": [[1e-6, 0], [0, 1e6]],
        "R": [[1, 0], [0, 1]], "N": [[0, 0], [0, 0]],
        "X": [[1e-6 / (math.sqrt(2e-6) + 1e-3), 0], [0, 1e3 + math.sqrt(2e6)]],
    })
    for c in cases:
        # Every case checked here against scipy too.
        X = scipy.linalg.solve_continuous_are(np.array(c["A"], float), np.array(c["B"], float),
                                              np.array(c["Q"], float), np.array(c["R"], float),
                                              s=np.array(c["N"], float))
        assert np.allclose(X, np.array(c["X"]), rtol=1e-8, atol=0), (c["name"], X, c["X"])
    return cases


print(json.dumps({
    "generator": f"python-control {control.__version__}, scipy {scipy.__version__}, numpy {np.__version__}",
    "models": [model_case("sweeps/models/quarter-car.toml", False),
               model_case("sweeps/models/quarter-car-lqr.toml", True)],
    "carex": carex(),
}, indent=1))
