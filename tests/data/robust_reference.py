#!/usr/bin/env python3
"""Reference disk margins and Riccati solutions from a second implementation.

Two families, written to tests/data/robust_reference.json:

"disk_margins": state feedback u = -K x around (A, B) -- K in python-control's
lqr convention, u = -K x (tests/data/model_reference.py writes u = K x; here
the sign is python-control's).  The margins are python-control's
control.disk_margins (slycot's ab13md mu bound for MIMO loops), computed as in
model_reference.py's disk_case: loop at a time with the other loops closed,
and all loops at once, at the plant input, L_in = K (sI - A)^-1 B, and at the
plant output (the states), L_out = (sI - A)^-1 B K; on a logspace grid of
20001 frequencies from 1e-3 below to 1e3 above the eigenvalue magnitudes (no
omega = 0, where an integrator in L has its pole).  "omega" is the grid
frequency (rad/s) of the smallest disk margin.  Infinite margins are null:
JSON has no Infinity.

The multiloop margin of a loop that decouples (a permutation makes A, B and K
block diagonal: PVTOL's lateral and vertical motion, the two integrators) is
the smallest of its blocks' multiloop margins, since mu of a block-diagonal
matrix under a diagonal uncertainty structure is the largest of the blocks'
mu.  Each block goes to control.disk_margins on its own: ab13md on the
reducible 6x6 PVTOL matrices takes from seconds to minutes a frequency.
LQR gain entries below 1e-12 max|K| (rounding in a decoupled design) are set
to zero, so that the design decouples exactly; the K written is that one.

The satellite is the MIMO "spinning satellite" of python-control's
examples/disk_margins.py (test_mimo, from the MathWorks diskmargin page):
P = ss([[0, 10], [-10, 0]], I, [[1, 10], [-10, 1]], 0) under the static
output feedback u = -[[1, -2], [0, 1]] y.  C commutes with A, so in the state
z = y = C x it is state feedback (A, B = C, K): the same L_in = K P and
L_out = P K as the example (checked below).  The double integrator LQR (the
satellite as a double integrator) is a case of its own.  PVTOL is
python-control's examples/pvtol-lqr.py linearised at hover with its third
design, Qx3 = diag(100, 10, 2 pi/5, 0, 0, 0), Qu3 = 0.1 diag(1, 10).

"riccati": scipy.linalg.solve_continuous_are on problems without a
stabilising solution (Hamiltonian eigenvalues on the imaginary axis, with
scipy's error text) and on a 12-state integrator chain over eight decades
of R, with the relative Frobenius residual of the solution.

    python3 -m venv /tmp/pyctl && /tmp/pyctl/bin/pip install control scipy numpy slycot
    /tmp/pyctl/bin/python tests/data/robust_reference.py   # writes tests/data/robust_reference.json

(about seven minutes here on two cores: the two disk_margins calls per loop
on 20001 points, the PVTOL output multiloop blocks most of it).
"""
import json
import math
import os

import control
import numpy as np
import scipy
import scipy.linalg

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "robust_reference.json")
POINTS = 20001


def finite(x):
    """A float, or None where it is infinite or NaN (JSON has no Infinity)."""
    x = float(x)
    return x if math.isfinite(x) else None


def eig_lists(M):
    """Eigenvalues of M sorted by (real, imag), as {"real": [...], "imag": [...]}."""
    ev = sorted(np.linalg.eigvals(np.asarray(M, float)), key=lambda z: (z.real, z.imag))
    return {"real": [float(z.real) for z in ev], "imag": [float(z.imag) for z in ev]}


def lqr_gain(A, B, Q, R):
    """python-control's LQR gain (u = -K x), entries below 1e-12 max|K| set to zero."""
    K = np.array(control.lqr(np.array(A, float), np.array(B, float),
                             np.array(Q, float), np.array(R, float))[0], float)
    K[np.abs(K) < 1e-12 * np.abs(K).max()] = 0.0
    return K


def frequency_grid(A, B, K):
    """model_reference.py's grid without omega = 0: 20001 logspace points from
    1e-3 min(|lambda|, 1) to 1e3 max(|lambda|, 1), lambda the nonzero open- and
    closed-loop eigenvalues."""
    ev = np.concatenate([np.linalg.eigvals(A - B @ K), np.linalg.eigvals(A)])
    mags = [abs(z) for z in ev if abs(z) > 0]
    lo, hi = 1e-3 * min(min(mags), 1.0), 1e3 * max(max(mags), 1.0)
    return np.logspace(math.log10(lo), math.log10(hi), POINTS)


def margin(L, omega, skew):
    """python-control's worst-case disk, gain (dB) and phase (deg) margins of
    the loop L on the grid, with the grid frequency of the smallest disk margin."""
    d, g, p = control.disk_margins(L, omega, skew=skew)
    per_omega = control.disk_margins(L, omega, skew=skew, returnall=True)[0]
    assert per_omega.min() == d
    return {"disk_margin": finite(d), "gain_margin_db": finite(g), "phase_margin_deg": finite(p),
            "omega": float(omega[int(np.argmin(per_omega))])}


def blocks(A, B, K):
    """Groups (states, inputs) that A, B and K couple: connected components of
    the graph on states and inputs with an edge for every nonzero entry."""
    n, m = B.shape
    parent = list(range(n + m))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def join(i, j):
        parent[find(i)] = find(j)

    for i, j in zip(*np.nonzero(A)):
        join(i, j)
    for i, k in zip(*np.nonzero(B)):
        join(i, n + k)
    for k, j in zip(*np.nonzero(K)):
        join(n + k, j)
    groups = {}
    for v in range(n + m):
        groups.setdefault(find(v), []).append(v)
    out = []
    for g in sorted(groups.values()):
        states = [v for v in g if v < n]
        inputs = [v - n for v in g if v >= n]
        # A block without inputs or without states has L = 0 there: its margin,
        # 2 / (1 + skew), is what every strictly proper loop reaches at high frequency.
        if states and inputs:
            out.append((states, inputs))
    return out


def multiloop(loops, omega, skew):
    """All loops at once: the smallest of the blocks' multiloop margins."""
    return min((margin(L, omega, skew) for L in loops), key=lambda r: r["disk_margin"])


def disk_case(name, A, B, K, skew=0.0, note=None):
    """Disk margins of u = -K x around (A, B), loop at a time (the others closed)
    and all loops at once, at the plant input and at the plant output."""
    A, B, K = (np.array(x, float) for x in (A, B, K))
    n, m = B.shape
    cl = A - B @ K
    omega = frequency_grid(A, B, K)
    BK = B @ K
    # Input channel i broken, the others closed: L_i = K_i (sI - (A - BK + B_i K_i))^-1 B_i.
    inp = [margin(control.ss(cl + np.outer(B[:, i], K[i]), B[:, [i]], K[[i]], 0), omega, skew)
           for i in range(m)]
    # State j broken: L_j = e_j (sI - (A - BK + (BK)_j e_j))^-1 (BK)_j.
    outp = []
    for j in range(n):
        e = np.zeros((1, n))
        e[0, j] = 1
        outp.append(margin(control.ss(cl + np.outer(BK[:, j], e), BK[:, [j]], e, 0), omega, skew))
    bl = blocks(A, B, K)
    mi = multiloop([control.ss(A[np.ix_(s, s)], B[np.ix_(s, u)], K[np.ix_(u, s)], 0) for s, u in bl],
                   omega, skew)
    mo = multiloop([control.ss(A[np.ix_(s, s)], BK[np.ix_(s, s)], np.eye(len(s)), 0) for s, u in bl],
                   omega, skew)
    out = {"name": name, "skew": skew, "A": A.tolist(), "B": B.tolist(), "K": K.tolist()}
    if note:
        out["note"] = note
    out.update({
        "closed_loop_eigenvalues": eig_lists(cl),
        "blocks": [{"states": s, "inputs": u} for s, u in bl],
        "omega_range": [float(omega[0]), float(omega[-1]), len(omega)],
        "input": {"loops": inp, "multiloop": mi},
        "output": {"loops": outp, "multiloop": mo},
    })
    return out


def spinning_satellite():
    """python-control's examples/disk_margins.py MIMO example as state feedback
    in z = y = C x: (A, C, K) with u = -K z.  Checks that its L_out is the
    example's P K."""
    A = np.array([[0.0, 10.0], [-10.0, 0.0]])
    C = np.array([[1.0, 10.0], [-10.0, 1.0]])
    Kc = np.array([[1.0, -2.0], [0.0, 1.0]])
    assert np.allclose(C @ A @ np.linalg.inv(C), A)
    P = control.ss(A, np.eye(2), C, 0)
    w = np.array([0.1, 1.0, 9.0, 30.0])
    ours = control.ss(A, C @ Kc, np.eye(2), 0)(1j * w)
    theirs = (P * control.ss([], [], [], Kc))(1j * w)
    assert np.allclose(ours, theirs, rtol=1e-12, atol=1e-12)
    return A, C, Kc


def pvtol(leak=0.0):
    """python-control's examples/pvtol-lqr.py: the PVTOL (states x, y, theta,
    xdot, ydot, thetadot; inputs F1, F2) linearised at hover, m = 4,
    J = 0.0475, r = 0.25, g = 9.8, c = 0.05, and its third LQR design.  `leak`
    is taken off the diagonal of the three position states; the gain is the
    design's for leak = 0."""
    m, J, r, g, c = 4.0, 0.0475, 0.25, 9.8, 0.05
    A = np.zeros((6, 6))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[3, 2] = -g  # (-ue0 sin(0) - ue1 cos(0)) / m with ue = (0, m g)
    A[3, 3] = A[4, 4] = -c / m
    B = np.zeros((6, 2))
    B[3, 0] = B[4, 1] = 1.0 / m
    B[5, 0] = r / J
    K = lqr_gain(A, B, np.diag([100.0, 10.0, 2 * math.pi / 5, 0.0, 0.0, 0.0]), 0.1 * np.diag([1.0, 10.0]))
    for i in range(3):
        A[i, i] -= leak
    return A, B, K


def disk_margin_cases():
    """The disk margin cases (see the module docstring)."""
    a1, b1 = [[0.0]], [[1.0]]
    k1 = lqr_gain(a1, b1, [[10.0]], [[2.0]])
    a2, b2 = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    k2 = lqr_gain(a2, b2, np.eye(2), [[1.0]])
    sat = spinning_satellite()
    sat_note = ("python-control examples/disk_margins.py test_mimo: P = ss([[0, 10], [-10, 0]], I, "
                "[[1, 10], [-10, 1]], 0), u = -[[1, -2], [0, 1]] y, written in the state z = y")
    pv_note = ("python-control examples/pvtol-lqr.py at hover, lqr(A, B, diag(100, 10, 2 pi/5, 0, 0, 0), "
               "0.1 diag(1, 10))")
    ao, bo = np.array([[0.0, 1.0], [-4.0, 0.0]]), np.array([[0.0], [1.0]])
    ai, bi = np.zeros((2, 2)), np.eye(2)
    return [
        disk_case("scalar integrator LQR", a1, b1, k1, note="lqr(0, 1, 10, 2): K = sqrt(5)"),
        disk_case("spinning satellite", *sat, note=sat_note),
        disk_case("double integrator LQR", a2, b2, k2, note="lqr([[0, 1], [0, 0]], [[0], [1]], I, 1)"),
        disk_case("PVTOL", *pvtol(), note=pv_note),
        disk_case("PVTOL leak", *pvtol(1e-6), note=pv_note + "; then A[i, i] -= 1e-6 for x, y, theta"),
        disk_case("undamped oscillator", ao, bo, lqr_gain(ao, bo, np.eye(2), [[1.0]]),
                  note="lqr([[0, 1], [-4, 0]], [[0], [1]], I, 1); L has poles at +-2j"),
        disk_case("two integrators", ai, bi, lqr_gain(ai, bi, np.diag([1.0, 4.0]), np.diag([1.0, 0.5]))),
        disk_case("scalar integrator LQR, skew 1", a1, b1, k1, skew=1.0),
        disk_case("double integrator LQR, skew 1", a2, b2, k2, skew=1.0),
        disk_case("spinning satellite, skew 1", *sat, skew=1.0, note=sat_note),
    ]


def hamiltonian(A, B, Q, R, N):
    """[[A - B R^-1 N', -B R^-1 B'], [-(Q - N R^-1 N'), -(A - B R^-1 N')']]."""
    Ri = np.linalg.inv(R)
    Ar = A - B @ Ri @ N.T
    return np.block([[Ar, -B @ Ri @ B.T], [-(Q - N @ Ri @ N.T), -Ar.T]])


def care_case(name, A, B, Q, R, N=None, note=None):
    """scipy's solve_continuous_are on one problem: X (null when scipy fails,
    with its error text), K = R^-1 (B' X + N'), the relative Frobenius residual
    |A'X + XA - (XB + N) R^-1 (B'X + N') + Q| / (|A'X| + |XA| + |(XB + N) R^-1 (B'X + N')| + |Q|),
    the Hamiltonian's eigenvalues and those of A - B K."""
    A, B, Q, R = (np.array(x, float) for x in (A, B, Q, R))
    Nm = np.zeros(B.shape) if N is None else np.array(N, float)
    out = {"name": name, "A": A.tolist(), "B": B.tolist(), "Q": Q.tolist(), "R": R.tolist(),
           "N": None if N is None else Nm.tolist()}
    if note:
        out["note"] = note
    out["hamiltonian_eigs"] = eig_lists(hamiltonian(A, B, Q, R, Nm))
    try:
        X = scipy.linalg.solve_continuous_are(A, B, Q, R, s=None if N is None else Nm)
    except (np.linalg.LinAlgError, ValueError) as e:
        out.update({"stabilizing": False, "X": None, "K": None, "residual": None, "error": str(e)})
        return out
    XBN = X @ B + Nm
    G = XBN @ np.linalg.solve(R, XBN.T)
    res = A.T @ X + X @ A - G + Q
    fro = np.linalg.norm
    K = np.linalg.solve(R, XBN.T)
    cl = np.linalg.eigvals(A - B @ K)
    out.update({
        "stabilizing": bool(np.all(cl.real < 0)),
        "X": X.tolist(), "K": K.tolist(),
        "residual": float(fro(res) / (fro(A.T @ X) + fro(X @ A) + fro(G) + fro(Q))),
        "closed_loop_eigenvalues": eig_lists(A - B @ K),
        "closed_loop_max_re": float(cl.real.max()),
        "closed_loop_max_abs_re": float(np.abs(cl.real).max()),
        "error": None,
    })
    return out


def riccati_cases():
    """The CARE cases: two without a stabilising solution, the 12-state chain."""
    cases = [care_case(
        "indefinite cross term (statefbk_test)",
        [[-2, 3, 1], [-1, 0, 0], [0, 1, 0]], [[-1], [0], [0]], np.eye(3), [[1]], [[1], [1], [2]],
        note="Q - N R^-1 N' is indefinite; the Hamiltonian has eigenvalues on the imaginary axis")]
    n = 12
    A = np.diag(np.ones(n - 1), 1) - 1e-2 * np.eye(n)
    B = np.zeros((n, 1))
    B[-1, 0] = 1.0
    for k in [0, 2, 4, 5, 6, 8]:
        cases.append(care_case(f"chain-12, R=1e-{k}", A, B, np.eye(n), [[10.0 ** -k]],
                               note="A = superdiagonal ones - 1e-2 I, B = e_12, Q = I"))
    cases.append(care_case(
        "Hamiltonian with a pole pair on the axis, uncontrollable",
        [[0, 1], [-1, 0]], [[0], [0]], np.eye(2), [[1]],
        note="B = 0: the oscillator is not stabilisable, Hamiltonian eigenvalues +-1j twice"))
    return cases


def main():
    data = {
        "generator": f"python-control {control.__version__}, scipy {scipy.__version__}, numpy {np.__version__}",
        "disk_margins": disk_margin_cases(),
        "riccati": riccati_cases(),
    }
    with open(OUT, "w") as f:
        json.dump(data, f, indent=1, allow_nan=False)
        f.write("\n")


if __name__ == "__main__":
    main()
