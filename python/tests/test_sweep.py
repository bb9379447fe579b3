"""Sweeps, certificates and worst cases through the package against the
binary: the same points file, column by column, bit for bit (both are the
library's CPU f64 path); a sweep given as a dict; certify and worst-case
with the commands' JSON."""
import csv
import json

import numpy as np
import pytest

import ridesweep
from conftest import REPO

QC_SWEEP = REPO / "sweeps" / "quarter-car-spring-damper.toml"


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    return {n: np.array([float(r[i]) if r[i] != "" else np.nan for r in body]) for i, n in enumerate(header)}


def test_sweep_columns_are_the_binarys_points_file(tmp_path, run_binary):
    code, _, err = run_binary("sweep", QC_SWEEP, "--backend", "cpu", "--out", tmp_path / "cli", "--no-maps")
    assert code == 0, err
    want = read_csv(tmp_path / "cli" / "points.csv")
    s = ridesweep.sweep(QC_SWEEP, backend="cpu", progress=False)
    got = s.columns
    assert list(got) == list(want)
    assert len(got["ks"]) == 96 * 96
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    summary = json.loads((tmp_path / "cli" / "summary.json").read_text())
    for key in ["points", "evaluated", "stable_fraction", "worst_point", "nominal_distance_to_boundary", "parameters"]:
        assert s.summary[key] == summary[key], key
    df = s.to_pandas()
    assert list(df.columns) == list(want) and len(df) == 96 * 96
    assert s.out.is_dir() and (s.out / "points.csv").exists()


def test_a_sweep_given_as_a_dict(tmp_path):
    spec = {
        "title": "quarter car, a dict",
        "model": "sweeps/models/quarter-car.toml",
        "axis": [{"param": "ks", "scale": [0.5, 2.0], "steps": 5},
                 {"param": "cs", "scale": [0.5, 2.0], "steps": 3}],
    }
    import os
    here = os.getcwd()
    os.chdir(REPO)
    try:
        s = ridesweep.sweep(spec, backend="cpu", out=tmp_path / "out", progress=False)
    finally:
        os.chdir(here)
    assert s.summary["points"] == 15 and s.summary["title"] == "quarter car, a dict"
    assert s.out == tmp_path / "out"
    m = ridesweep.load_model(REPO / "sweeps" / "models" / "quarter-car.toml")
    # the grid's corner (ks, cs) = (0.5, 0.5) x nominal: its abscissa is the model's there
    ks, cs = s.columns["ks"], s.columns["cs"]
    i = int(np.flatnonzero((ks == 8000.0) & (cs == 500.0))[0])
    ev = m.analyze(ks=8000.0, cs=500.0)["eigenvalues"]
    assert abs(s.columns["spectral_abscissa"][i] - max(ev.real)) < 1e-10 * max(abs(ev))


def strip_times(v):
    """The JSON without its wall-clock entries."""
    return {k: v2 for k, v2 in v.items() if not (k.endswith("_s") or k.endswith("per_s"))}


def test_certify_is_the_commands_json(run_binary):
    file = REPO / "sweeps" / "quarter-car-spring-damper.toml"
    code, out, err = run_binary("certify", "--sweep", file, "--backend", "cpu", "--json")
    assert code == 0, err
    got = ridesweep.certify(file, backend="cpu")
    assert strip_times(got) == strip_times(json.loads(out))
    assert got["stable_for_all"] is True


def strip_times_deep(v):
    """The JSON without wall-clock entries at any depth."""
    if isinstance(v, dict):
        return {k: strip_times_deep(x) for k, x in v.items() if not (k.endswith("_s") or k.endswith("per_s"))}
    if isinstance(v, list):
        return [strip_times_deep(x) for x in v]
    return v


def test_certify_ride_is_the_commands_json(run_binary):
    file = REPO / "tests" / "data" / "ride" / "quarter-car-box.toml"
    args = ("certify", "--sweep", file, "--backend", "cpu", "--json", "--ride", "--output", "body_accel")
    code, out, err = run_binary(*args)
    assert code == 0, err
    got = ridesweep.certify(file, backend="cpu", ride=True, outputs=["body_accel"])
    assert strip_times_deep(got) == strip_times_deep(json.loads(out))
    r = got["ride"]["outputs"]["body_accel"]
    assert r["lower"] <= r["upper"] and (r["upper"] - r["lower"]) <= 1e-2 * r["upper"]
    assert got["ride"]["batch"]["points"] > 0
    with pytest.raises(ridesweep.InputError, match="ride=True"):
        ridesweep.certify(file, backend="cpu", outputs=["body_accel"])
    with pytest.raises(ridesweep.InputError, match="no output of that name"):
        ridesweep.certify(file, backend="cpu", ride=True, outputs=["nope"])


def test_design_robust_is_the_commands_json(run_binary):
    file = REPO / "tests" / "data" / "design_robust" / "quarter-car-ks-cs.toml"
    code, out, err = run_binary("design", "robust", "--sweep", file, "--method", "lmi", "--json")
    assert code == 0, err
    got = ridesweep.design_robust(file, method="lmi")
    assert strip_times_deep(got) == strip_times_deep(json.loads(out))
    assert got["method"] == "lmi" and got["stable_for_all"] is True
    c = got["cost"]
    # The LMI's optimum bounds the cost at every point of the box: at the
    # real point of the certified interval's lower end too.
    assert c["nominal"] <= c["lower"] <= c["upper"]
    assert c["lower"] <= got["lmi_bound"] * (1 + 1e-9)
    assert np.array(got["gains"]).shape == (1, len(got["states"]))
    with pytest.raises(ridesweep.InputError, match="tuned"):
        ridesweep.design_robust(file, method="best")
    with pytest.raises(ridesweep.InputError, match="tune_time_limit"):
        ridesweep.design_robust(file, tune_time_limit=0)


def test_worst_case_is_the_commands_json(run_binary):
    file = REPO / "sweeps" / "active-critical-gains.toml"
    code, out, err = run_binary("worst-case", "--sweep", file, "--backend", "cpu", "--json", "--steps", "8")
    assert code == 0, err
    got = ridesweep.worst_case(file, backend="cpu", steps=8)
    assert got == json.loads(out)
    assert set(got["worst_point"]) == set(got["names"])


def test_the_gil_is_released_while_a_sweep_computes():
    """Another Python thread runs while a sweep computes in Rust: holding the
    GIL through the call would leave this loop a tick or two."""
    import threading
    import time

    done = threading.Event()
    worker = threading.Thread(target=lambda: (ridesweep.sweep(QC_SWEEP, backend="cpu", progress=False), done.set()))
    ticks = 0
    worker.start()
    while not done.is_set() and worker.is_alive():
        ticks += 1
        time.sleep(0.001)
    worker.join()
    assert done.is_set()
    assert ticks >= 10, ticks
