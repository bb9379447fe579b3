"""The shipped model files through the package against python-control and
scipy (a second implementation): closed-loop eigenvalues, rms by the Lyapunov
equation, LQR with cross terms, disk margins. Tolerances are those the Rust
suite uses against the same reference (tests/models.rs): eigenvalues 1e-10 of
max|λ|, rms 1e-9 relative, gains 1e-8 of max|K|."""
import json
import math

import control
import numpy as np
import pytest

import ridesweep
from conftest import MODELS

SHIPPED = sorted(p.name for p in MODELS.glob("*.toml"))


def test_the_shipped_models_are_found():
    for name in ["quarter-car.toml", "quarter-car-lqr.toml", "half-car.toml", "tracv-active.toml"]:
        assert name in SHIPPED


def eigenvalue_tolerance(w, want, scale):
    """How far two correct eigenvalue solvers may differ at w: 1e-10 of the
    largest |λ| for a simple eigenvalue, and for one of a cluster of m (a
    Jordan block, as in companion-sextic.toml's (s² + s + 1)³) the
    perturbation bound of a defective eigenvalue, 10 (ε)^(1/m) of it."""
    m = sum(1 for v in want if abs(v - w) <= 1e-3 * scale)
    return 1e-10 * scale if m == 1 else 10 * np.finfo(float).eps ** (1 / m) * scale


def match_eigenvalues(got, want):
    """Largest distance, relative to its tolerance, after pairing each wanted
    eigenvalue with the nearest unused one (≤ 1 passes)."""
    got, worst = list(got), 0.0
    assert len(got) == len(want)
    scale = max(abs(np.asarray(want)))
    for w in want:
        i = int(np.argmin([abs(g - w) for g in got]))
        worst = max(worst, abs(got.pop(i) - w) / eigenvalue_tolerance(w, want, scale))
    return worst


@pytest.mark.parametrize("name", SHIPPED)
def test_eigenvalues_and_rms_match_python_control(name):
    m = ridesweep.load_model(MODELS / name)
    r = m.analyze()
    mx = m.matrices()
    sys = m.to_statespace(closed_loop=True)
    acl = mx["A"] + mx["B"] @ mx["K"]
    np.testing.assert_array_equal(sys.A, acl)
    want = control.poles(sys)
    scale = max(abs(want))
    assert match_eigenvalues(r["eigenvalues"], want) <= 1, name
    assert r["eigenvalues"].dtype == complex
    assert r["stable"] == bool(np.all(want.real < 0))
    if not m.noises or not r["stable"]:
        assert "rms" not in r
        return
    e = mx["E"]
    p = control.lyap(acl, e @ e.T)
    ccl = mx["C"] + mx["D"] @ mx["K"]
    rms = np.sqrt(np.diag(ccl @ p @ ccl.T))
    for out, w in zip(m.outputs, rms):
        assert abs(r["rms"][out] / w - 1) < 1e-9, (name, out, r["rms"][out], w)
    assert set(r["units"]) == set(m.outputs)


@pytest.mark.parametrize("name", SHIPPED)
def test_modes_are_what_damp_gives(name):
    """Modes as python-control's damp: natural frequency |λ| and damping ratio
    −Re λ/|λ| of every pole; ours list a pair once (Im > 0), so damp's poles
    with Im ≥ 0 are exactly our modes."""
    m = ridesweep.load_model(MODELS / name)
    modes = m.analyze()["modes"]
    wn, zeta, poles = control.damp(m.to_statespace(closed_loop=True), doprint=False)
    upper = [(p, w, z) for p, w, z in zip(poles, wn, zeta) if p.imag >= 0]
    assert len(modes) == len(upper), name
    scale = max(wn)  # |λ| in 1/time unit, as the eigenvalues
    for p, w, z in upper:
        tol = eigenvalue_tolerance(p, poles, scale)
        mode = min(modes, key=lambda x: abs(complex(x["eigenvalue"]["re"], x["eigenvalue"]["im"]) - p))
        assert abs(complex(mode["eigenvalue"]["re"], mode["eigenvalue"]["im"]) - p) <= tol
        # damp's frequency is in rad per the system's time unit; ours in rad/s.
        assert abs(mode["natural_frequency_rad_s"] * m.seconds_per_unit - w) <= tol, name
        assert abs(mode["damping_ratio"] - z) <= max(1e-9, 2 * tol / w), name
        assert math.isclose(mode["natural_frequency_hz"] * 2 * math.pi, mode["natural_frequency_rad_s"])
        assert (mode["period_s"] is None) == (p.imag == 0)


def test_lqr_with_cross_terms_matches_python_control():
    """quarter-car-lqr weighs outputs with a feedthrough D, so its cost has
    the cross term N = C' Qy D: python-control's lqr(A, B, Q, R, N) with
    Q = C'QyC, R = R + D'QyD, N = C'QyD gives -K."""
    m = ridesweep.load_model(MODELS / "quarter-car-lqr.toml")
    par = m.parameters
    mx = m.matrices()
    qy = np.diag([par["q_accel"], par["q_travel"], par["q_tyre"]])
    c, d = mx["C"], mx["D"]
    q, r, n = c.T @ qy @ c, np.array([[par["r_force"]]]) + d.T @ qy @ d, c.T @ qy @ d
    assert np.abs(n).max() > 0, "the design has cross terms"
    k_ctl, _, e_ctl = control.lqr(mx["A"], mx["B"], q, r, n)
    design = m.lqr()
    k = design["gains"]
    assert np.abs(k + k_ctl).max() < 1e-8 * np.abs(k_ctl).max()
    np.testing.assert_array_equal(k, mx["K"])
    assert match_eigenvalues(design["closed_loop_eigenvalues"], e_ctl) <= 1
    assert design["riccati_relative_residual"] < 1e-12


def toml_matrix(a):
    """A matrix as a TOML array of rows (repr: exact round trip)."""
    return "[" + ", ".join("[" + ", ".join(repr(float(x)) for x in row) + "]" for row in a) + "]"


def test_lqr_with_explicit_cross_weights(tmp_path):
    """An [lqr] table with Q, R and a cross weight N written out, on the
    quarter car given a random actuator column (seeded)."""
    base = ridesweep.load_model(MODELS / "quarter-car.toml").matrices()
    n = base["A"].shape[0]
    rng = np.random.default_rng(7)
    g = rng.standard_normal((n, n))
    q = g @ g.T + np.eye(n)
    nq = 0.1 * rng.standard_normal((n, 1))
    b = rng.standard_normal((n, 1))
    c = base["C"]
    model = ridesweep.from_statespace((base["A"], np.hstack([b, base["E"]]), c, np.zeros((c.shape[0], 2))), noises=[1])
    file = tmp_path / "qc.toml"
    file.write_text(model.to_toml() + f"\n[lqr]\nQ = {toml_matrix(q)}\nR = [[0.5]]\nN = {toml_matrix(nq)}\n")
    design = ridesweep.load_model(file).lqr()
    k_ctl, _, e_ctl = control.lqr(base["A"], b, q, np.array([[0.5]]), nq)
    assert np.abs(design["gains"] + k_ctl).max() < 1e-8 * np.abs(k_ctl).max()
    assert match_eigenvalues(design["closed_loop_eigenvalues"], e_ctl) <= 1


def disk_reference(a, b, k, omega, skew):
    """python-control's disk margins of u = K x around (A, B), as
    tests/data/model_reference.py computes them: loop at a time (the others
    closed) and all loops at once, at the plant input and output."""
    n, m = b.shape
    cl = a + b @ k
    dm = lambda L: control.disk_margins(L, omega, skew=skew)
    inp = [dm(control.ss(cl - np.outer(b[:, i], k[i]), b[:, [i]], -k[[i]], 0)) for i in range(m)]
    bk = b @ k
    outp = []
    for j in range(n):
        e = np.zeros((1, n))
        e[0, j] = 1
        outp.append(dm(control.ss(cl - np.outer(bk[:, j], e), bk[:, [j]], -e, 0)))
    return {
        "input": (inp, dm(control.ss(a, b, -k, 0))),
        "output": (outp, dm(control.ss(a, -bk, np.eye(n), 0))),
    }


def expected_phase(pm, alpha, skew):
    """python-control writes 90 deg wherever gamma_max = N/D is exactly
    infinite in floating point (D = 1 - alpha (1 + skew)/2 = 0: a state that K
    does not feed back, S_ii = 1) and the angle where the unit circle meets the
    disk's boundary everywhere else; ridesweep gives that angle throughout
    (acos gamma_min at D = 0; issue 23 section 5, as tests/models.rs)."""
    if pm == 90.0 and abs(1 - 0.5 * alpha * (1 + skew)) < 1e-12:
        return math.degrees(math.acos((1 - 0.5 * alpha * (1 - skew)) / (1 + 0.5 * alpha * (1 + skew))))
    return pm


@pytest.mark.parametrize("name,skew", [("quarter-car-lqr.toml", 0.0), ("quarter-car-lqr.toml", 1.0), ("tracv-active.toml", 0.0)])
def test_disk_margins_match_python_control(name, skew):
    """The grid is dense (4001 points over the model's frequencies) and holds
    every frequency ridesweep reports, so python-control's grid minimum is at
    most ridesweep's value there: a loop's margin agrees to 1e-6, the
    multiloop (slycot's mu bound) within [1 - 1e-3, 1 + 1e-6] as in the Rust
    suite."""
    m = ridesweep.load_model(MODELS / name)
    got = m.disk_margins(skew=skew)
    assert got["skew"] == skew
    mx = m.matrices()
    a, b, k = mx["A"], mx["B"], mx["K"]
    seconds = m.seconds_per_unit
    w_ours = [2 * math.pi * seconds * x["frequency_hz"] for side in ("input", "output")
              for x in got[side]["loops"] + [got[side]["multiloop"]]]
    mags = [abs(z) for z in np.concatenate([np.linalg.eigvals(a + b @ k), np.linalg.eigvals(a)]) if abs(z) > 0]
    grid = np.logspace(math.log10(1e-3 * min(mags)), math.log10(1e3 * max(mags)), 4001)
    omega = np.unique(np.concatenate([grid, [w for w in w_ours if w > 0]]))
    want = disk_reference(a, b, k, omega, skew)
    for side in ("input", "output"):
        loops, multi = want[side]
        assert len(got[side]["loops"]) == len(loops)
        for g, (alpha, gm, pm) in zip(got[side]["loops"], loops):
            assert abs(g["disk_margin"] - alpha) <= 1e-6 * alpha, (side, g, alpha)
            if math.isfinite(gm):
                assert abs(g["gain_margin_db"] - gm) <= 1e-5 * max(gm, 1.0), (side, g, gm)
            assert abs(g["phase_margin_deg"] - expected_phase(pm, alpha, skew)) <= 1e-5 * max(pm, 1.0), (side, g, pm)
        alpha = multi[0]
        g = got[side]["multiloop"]["disk_margin"]
        assert alpha * (1 - 1e-3) <= g <= alpha * (1 + 1e-6), (side, g, alpha)


def test_sensitivity_and_margins_are_the_commands_json(run_binary):
    """The package's sensitivity and margins are the CLI's JSON (less the
    `files` the command adds)."""
    path = MODELS / "quarter-car-lqr.toml"
    m = ridesweep.load_model(path)
    code, out, err = run_binary("sensitivity", "--model", path, "--json")
    assert code == 0, err
    cli = json.loads(out)
    assert cli.pop("files") == []
    assert m.sensitivity() == cli
    code, out, err = run_binary("margins", "--model", path, "--json")
    assert code == 0, err
    assert m.margins() == json.loads(out)
    code, out, err = run_binary("disk-margins", "--model", path, "--json", "--skew", "0.5")
    assert code == 0, err
    assert m.disk_margins(0.5) == json.loads(out)


@pytest.mark.parametrize("name", ["quarter-car-lqr.toml", "half-car.toml", "tracv-blind.toml"])
def test_analyze_is_the_commands_json(run_binary, name):
    code, out, err = run_binary("analyze", "--model", MODELS / name, "--json")
    assert code == 0, err
    cli = json.loads(out)
    r = ridesweep.load_model(MODELS / name).analyze()
    np.testing.assert_array_equal(r.pop("eigenvalues"), [complex(z["re"], z["im"]) for z in cli.pop("eigenvalues")])
    if "gains" in cli:
        np.testing.assert_array_equal(r.pop("gains"), np.array(cli.pop("gains")))
    assert r == cli


def test_with_parameters_moves_the_nominal():
    m = ridesweep.load_model(MODELS / "quarter-car.toml")
    stiff = m.with_parameters(ks=32000.0)
    assert stiff.parameters["ks"] == 32000.0 and m.parameters["ks"] == 16000.0
    assert list(stiff.parameters) == list(m.parameters)
    np.testing.assert_array_equal(stiff.matrices()["A"], m.matrices(ks=32000.0)["A"])
    assert stiff.analyze()["rms"] == m.analyze(ks=32000.0)["rms"]
    assert stiff.analyze()["rms"] != m.analyze()["rms"]
