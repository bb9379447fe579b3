"""Models from and to python-control: python-control's own example systems
through from_statespace -> analyze (eigenvalues and Lyapunov rms against
python-control), to_toml read by the binary (the same analysis), and
to_statespace giving the matrices back."""
import json

import control
import numpy as np
import pytest

import ridesweep
from test_models import match_eigenvalues


def servomech():
    """A mass-spring-damper with a force input F and a white-noise force w,
    outputs position and acceleration (D feeds F, not w, to the acceleration)."""
    m, b, k = 1.5, 0.4, 3.0
    return control.ss([[0, 1], [-k / m, -b / m]], [[0, 0], [1 / m, 0.3]], [[1, 0], [-k / m, -b / m]],
                      [[0, 0], [1 / m, 0]], inputs=["F", "w"], outputs=["x", "acc"], states=["q", "qdot"])


def pvtol():
    """python-control's examples/pvtol-lqr.py, linearised at hover (6 states,
    2 force inputs), with its LQR gain closed around it and the two forces
    kept as inputs: a stable closed loop; the first input is the noise."""
    m, J, r, g, c = 4.0, 0.0475, 0.25, 9.8, 0.05
    A = np.array([[0, 0, 0, 1, 0, 0], [0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 1],
                  [0, 0, -g, -c / m, 0, 0], [0, 0, 0, 0, -c / m, 0], [0, 0, 0, 0, 0, 0]], float)
    B = np.array([[0, 0], [0, 0], [0, 0], [1 / m, 0], [0, 1 / m], [r / J, 0]], float)
    C = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]], float)
    K, _, _ = control.lqr(A, B, np.diag([100, 10, 2 * np.pi / 5, 0, 0, 0]), 0.1 * np.diag([1, 10]))
    return control.ss(A - B @ K, B, C, np.zeros((2, 2)))


def seeded_rss(seed):
    """A stable random system from python-control's rss (seeded numpy RNG)."""
    np.random.seed(seed)
    return control.rss(5, 2, 3, strictly_proper=True)


CASES = [("servomech", servomech, [1]), ("pvtol", pvtol, [0]),
         ("rss-1", lambda: seeded_rss(1), [2]), ("rss-2", lambda: seeded_rss(2), [0, 1])]


@pytest.mark.parametrize("name,make,noises", CASES, ids=[c[0] for c in CASES])
def test_from_statespace_analyze_matches_python_control(name, make, noises):
    sys = make()
    m = ridesweep.from_statespace(sys, noises=noises, name=name)
    assert m.name == name and len(m.noises) == len(noises)
    assert len(m.inputs) + len(m.noises) == sys.ninputs
    r = m.analyze()
    want = control.poles(sys)
    assert match_eigenvalues(r["eigenvalues"], want) <= 1
    assert r["stable"] and all(want.real < 0)
    e = np.asarray(sys.B)[:, noises]
    p = control.lyap(np.asarray(sys.A), e @ e.T)
    rms = np.sqrt(np.diag(np.asarray(sys.C) @ p @ np.asarray(sys.C).T))
    got = np.array([r["rms"][o] for o in m.outputs])
    # An output the noise cannot reach (PVTOL's altitude under the lateral
    # force) has rms 0 exactly; both sides then hold rounding noise only.
    zero = rms < 1e-12 * rms.max()
    assert np.all(got[zero] < 1e-12 * rms.max()), (got, rms)
    assert np.all(np.abs(got[~zero] / rms[~zero] - 1) < 1e-9), (got, rms)


@pytest.mark.parametrize("name,make,noises", CASES, ids=[c[0] for c in CASES])
def test_to_toml_is_a_model_file_the_binary_reads(tmp_path, run_binary, name, make, noises):
    m = ridesweep.from_statespace(make(), noises=noises, name=name)
    file = tmp_path / f"{name}.toml"
    file.write_text(m.to_toml())
    code, out, err = run_binary("analyze", "--model", file, "--json")
    assert code == 0, err
    cli = json.loads(out)
    again = ridesweep.load_model(file)
    r = again.analyze()
    np.testing.assert_array_equal(r.pop("eigenvalues"), [complex(z["re"], z["im"]) for z in cli.pop("eigenvalues")])
    assert r == cli
    for k, v in m.matrices().items():
        np.testing.assert_array_equal(v, again.matrices()[k])


@pytest.mark.parametrize("name,make,noises", CASES, ids=[c[0] for c in CASES])
def test_to_statespace_gives_the_system_back(name, make, noises):
    sys = make()
    m = ridesweep.from_statespace(sys, noises=noises, name=name)
    back = m.to_statespace(closed_loop=False)
    order = [j for j in range(sys.ninputs) if j not in noises] + list(noises)
    np.testing.assert_array_equal(back.A, sys.A)
    np.testing.assert_array_equal(back.B, np.asarray(sys.B)[:, order])
    np.testing.assert_array_equal(back.C, sys.C)
    np.testing.assert_array_equal(back.D, np.asarray(sys.D)[:, order])
    assert back.input_labels == m.inputs + m.noises


def test_arrays_and_labels():
    """A tuple of arrays works; python-control's labels become names."""
    a, b, c, d = [[-1.0]], [[1.0, 2.0]], [[3.0]], [[0.5, 0.0]]
    m = ridesweep.from_statespace((a, b, c, d), noises=[1])
    assert (m.states, m.inputs, m.noises, m.outputs) == (["x1"], ["u1"], ["u2"], ["y1"])
    # rms of x' = -x + 2w, y = 3x: 3 * sqrt(4/2)
    assert abs(m.analyze()["rms"]["y1"] - 3 * np.sqrt(2.0)) < 1e-14
    sys = control.ss(a, b, c, d)
    assert ridesweep.from_statespace(sys, noises=[1]).inputs == ["u_0"]


def test_closed_loop_statespace_of_a_feedback_model(tmp_path):
    """to_statespace(closed_loop=True) closes u = K x: A + BK, C + DK."""
    text = ridesweep.from_statespace(([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])).to_toml()
    file = tmp_path / "double-integrator.toml"
    file.write_text(text + "\n[feedback]\nK = [[-1.0, -1.4]]\n")
    m = ridesweep.load_model(file)
    cl = m.to_statespace()
    np.testing.assert_array_equal(cl.A, [[0.0, 1.0], [-1.0, -1.4]])
    # |λ| = 1: a distance below 1e-14, in units of the 1e-10 tolerance.
    assert match_eigenvalues(m.analyze()["eigenvalues"], control.poles(cl)) < 1e-4
