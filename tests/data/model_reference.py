#!/usr/bin/env python3
"""Reference numbers for tests/models.rs from a second implementation.

python-control (lqr, lyap, pade) and numpy/scipy compute, for the shipped
model files, the closed-loop eigenvalues, the LQR gain (with the cross term
N = C' Qy D of output weights) and the rms of every output, from matrices
written out here by hand (not parsed from the TOML files; the half car from
its mass, stiffness and damping matrices and python-control's Pade delay). It also writes
continuous Riccati benchmark problems whose exact solution X is known in
closed form (CAREX, Abels & Benner 1999, Example 1.1; scalar families over
twelve decades of scaling, with and without a cross term).

    python3 -m venv /tmp/pyctl && /tmp/pyctl/bin/pip install control scipy numpy
    /tmp/pyctl/bin/pip install slycot   # python-control's MIMO disk margins
    /tmp/pyctl/bin/python tests/data/model_reference.py > tests/data/model_reference.json

(tests/data/tracv_active_loop.json holds the built-in active design's A, B
and K; the unit test the_disk_margin_reference_loop_is_the_built_in_design
checks it and prints the new text when the design changes.)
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


def half_car():
    """The half car from mass, stiffness and damping matrices, with the rear
    wheel's delay from python-control's own Pade approximation (control.pade,
    realised by control.tf2ss): another realisation than the model file's,
    with the same eigenvalues and rms."""
    m, I, a, b, muf, mur = 1200.0, 2100.0, 1.2, 1.5, 40.0, 45.0
    ksf, ksr, csf, csr, ktf, ktr = 20000.0, 22000.0, 1500.0, 1600.0, 200000.0, 200000.0
    V, road_class, n0, nc = 20.0, 1.0, 0.1, 0.01
    # q = (zb, th, zuf, zur); suspension deflections s = T q, T = [[1, a, -1, 0], [1, -b, 0, -1]].
    Tm = np.array([[1, a, -1, 0], [1, -b, 0, -1]])
    M = np.diag([m, I, muf, mur])
    Ks = Tm.T @ np.diag([ksf, ksr]) @ Tm + np.diag([0, 0, ktf, ktr])
    Cs = Tm.T @ np.diag([csf, csr]) @ Tm
    Fr = np.array([[0, 0], [0, 0], [ktf, 0], [0, ktr]])  # road heights (front, rear) -> forces
    Mi = np.linalg.inv(M)
    Am = np.block([[np.zeros((4, 4)), np.eye(4)], [-Mi @ Ks, -Mi @ Cs]])
    Bm = np.vstack([np.zeros((4, 2)), Mi @ Fr])
    # Road height: zr' = -ac zr + g w.
    ac = 2 * PI * nc * V
    g = PI * n0 * math.sqrt(2 * 16e-6 * 4**road_class * V)
    # Delay (2,2) Pade from python-control.
    num, den = control.pade((a + b) / V, 2)
    sp = control.tf2ss(num, den)
    Ap, Bp, Cp, Dp = (np.asarray(x, float) for x in (sp.A, sp.B, sp.C, sp.D))
    # State x = (q, q', zr, xp): rear road = Cp xp + Dp zr.
    n = 8 + 1 + Ap.shape[0]
    A = np.zeros((n, n))
    A[:8, :8] = Am
    A[:8, 8] = Bm[:, 0] + Bm[:, 1] * Dp[0, 0]
    A[:8, 9:] = np.outer(Bm[:, 1], Cp[0])
    A[8, 8] = -ac
    A[9:, 8] = Bp[:, 0]
    A[9:, 9:] = Ap
    E = np.zeros((n, 1))
    E[8, 0] = g
    acc = A[4:6, :]  # body heave and pitch accelerations
    C = np.zeros((6, n))
    C[0:2] = acc
    C[2, :4] = Tm[0]
    C[3, :4] = Tm[1]
    C[4, 2], C[4, 8] = 1, -1
    C[5, 3] = 1
    C[5, 8] = -Dp[0, 0]
    C[5, 9:] = -Cp[0]
    return A, E, C


def model_case(file, active):
    A, E, C, K = quarter_car(active) if active is not None else (*half_car(), None)
    P = control.lyap(A, E @ E.T)
    rms = np.sqrt(np.diag(C @ P @ C.T))
    ev = np.linalg.eigvals(A)
    ev = sorted(ev, key=lambda z: (z.real, z.imag))
    out = {
        "file": file,
        "eigenvalues": [[z.real, z.imag] for z in ev],
        "rms": {name: float(v) for name, v in zip(
            ["body_accel", "travel", "tyre_defl"] if active is not None
            else ["body_accel", "pitch_accel", "travel_f", "travel_r", "tyre_f", "tyre_r"], rms)},
    }
    # python-control's damp: natural frequency (rad/s) and damping ratio of
    # every pole, a pair's two poles each.
    wn, zeta, poles = control.damp(control.ss(A, E, C, np.zeros((C.shape[0], E.shape[1]))),
                                   doprint=False)
    out["damp"] = [[p.real, p.imag, w, z] for p, w, z in zip(poles, wn, zeta)]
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


def disk_case(name, A, B, K, skew=0.0):
    """Disk margins of skew `skew` (0: balanced) of u = K x around (A, B) by python-control's
    disk_margins (slycot's mu bound for the multiloop ones) on a dense grid:
    loop at a time (the others closed) and all loops at once, at the plant
    input (L = -K (sI - A)^-1 B) and output (L = -(sI - A)^-1 B K)."""
    A, B, K = (np.array(x, float) for x in (A, B, K))
    n, m = B.shape
    cl = A + B @ K
    mags = [abs(z) for z in np.concatenate([np.linalg.eigvals(cl), np.linalg.eigvals(A)]) if abs(z) > 0]
    lo, hi = 1e-3 * min(min(mags), 1.0), 1e3 * max(max(mags), 1.0)
    omega = np.concatenate([[0.0], np.logspace(math.log10(lo), math.log10(hi), 20001)])

    def dm(L):
        d, g, p = control.disk_margins(L, omega, skew=skew)
        # An infinite gain margin (disk radius 2) is null: JSON has no Infinity.
        return {"disk_margin": float(d), "gain_margin_db": float(g) if math.isfinite(g) else None,
                "phase_margin_deg": float(p)}

    out = {"name": name, "skew": skew, "A": A.tolist(), "B": B.tolist(), "K": K.tolist()}
    inp = [dm(control.ss(cl - np.outer(B[:, i], K[i]), B[:, [i]], -K[[i]], 0)) for i in range(m)]
    outp = []
    BK = B @ K
    for j in range(n):
        e = np.zeros((1, n))
        e[0, j] = 1
        outp.append(dm(control.ss(cl - np.outer(BK[:, j], e), BK[:, [j]], -e, 0)))
    out["input"] = {"loops": inp, "multiloop": dm(control.ss(A, B, -K, 0))}
    out["output"] = {"loops": outp, "multiloop": dm(control.ss(A, -BK, np.eye(n), 0))}
    return out


def disk():
    tracv = json.load(open("tests/data/tracv_active_loop.json"))
    A, E, C, K = quarter_car(True)
    qc_A = A - np.array([[0], [0], [1 / 250.0], [-1 / 35.0], [0]]) @ K
    qc_B = np.array([[0], [0], [1 / 250.0], [-1 / 35.0], [0]])
    return [disk_case("tracv active", tracv["A"], tracv["B"], tracv["K"]),
            disk_case("quarter-car-lqr", qc_A, qc_B, K),
            disk_case("tracv active, skew 0.5", tracv["A"], tracv["B"], tracv["K"], 0.5),
            disk_case("tracv active, skew -0.5", tracv["A"], tracv["B"], tracv["K"], -0.5),
            disk_case("quarter-car-lqr, skew 1", qc_A, qc_B, K, 1.0)]


print(json.dumps({
    "generator": f"python-control {control.__version__}, scipy {scipy.__version__}, numpy {np.__version__}",
    "models": [model_case("sweeps/models/quarter-car.toml", False),
               model_case("sweeps/models/quarter-car-lqr.toml", True),
               model_case("sweeps/models/half-car.toml", None)],
    "carex": carex(),
    "disk_margins": disk(),
}, indent=1))
