"""Model.export against ridesweep export: the same library path, so the same
bytes; the npz read back by numpy equals Model.matrices bit for bit."""
import json

import numpy as np
import pytest

import ridesweep
from conftest import MODELS


def test_export_npz_is_the_binarys_and_the_matrices(tmp_path, run_binary):
    f = MODELS / "quarter-car-lqr.toml"
    m = ridesweep.load_model(f)
    mine, theirs = tmp_path / "py.npz", tmp_path / "bin.npz"
    m.export(mine, "npz", ks=20000.0)
    code, _, err = run_binary(
        "export", "--model", f, "--set", "ks=20000", "--format", "npz", "--out", theirs
    )
    assert code == 0, err
    assert mine.read_bytes() == theirs.read_bytes()
    z = np.load(mine)
    mx = m.matrices(ks=20000.0)
    for k in "ABECDK":
        assert z[k].dtype == np.dtype("<f8")
        assert z[k].tobytes() == np.ascontiguousarray(mx[k], dtype="<f8").tobytes(), k
    assert list(z["states"]) == m.states and list(z["outputs"]) == m.outputs
    names = list(z["parameter_names"])
    assert z["parameter_values"][names.index("ks")] == 20000.0


def test_export_json_is_the_binarys(tmp_path, run_binary):
    f = MODELS / "half-car.toml"
    m = ridesweep.load_model(f)
    m.export(tmp_path / "m.json", "json")
    code, out, err = run_binary("export", "--model", f, "--format", "json")
    assert code == 0, err
    assert json.loads((tmp_path / "m.json").read_text()) == json.loads(out)


def test_export_refuses_an_unknown_format(tmp_path):
    m = ridesweep.load_model(MODELS / "quarter-car.toml")
    with pytest.raises(ridesweep.InputError, match="npz"):
        m.export(tmp_path / "m.mat", "mat")
    assert not list(tmp_path.iterdir())
