"""Every exception class the package raises, with the CLI's message: bad
input (InputError, a ValueError), numerical failure (NumericalError, an
ArithmeticError), the device (DeviceError, a RuntimeError), and Ctrl-C
(KeyboardInterrupt, the stored chunks kept)."""
import os
import signal
import subprocess
import sys
import time

import pytest

import ridesweep
from conftest import MODELS, REPO


def test_the_classes_are_the_builtin_kinds():
    assert issubclass(ridesweep.InputError, ValueError)
    assert issubclass(ridesweep.NumericalError, ArithmeticError)
    assert issubclass(ridesweep.DeviceError, RuntimeError)


def test_a_bad_model_file_names_file_line_and_entry(tmp_path, run_binary):
    text = (MODELS / "quarter-car.toml").read_text().replace('"-ks/ms"', '"-ks/mss"', 1)
    file = tmp_path / "bad.toml"
    file.write_text(text)
    with pytest.raises(ridesweep.InputError) as e:
        ridesweep.load_model(file)
    code, _, err = run_binary("analyze", "--model", file)
    assert code == 2
    assert err.strip() == f"error: {e.value}"
    assert "line" in str(e.value) and "unknown name `mss`" in str(e.value)


def test_input_errors_of_the_api():
    m = ridesweep.load_model(MODELS / "quarter-car.toml")
    with pytest.raises(ridesweep.InputError, match="no parameter `kss`"):
        m.with_parameters(kss=1.0)
    with pytest.raises(ridesweep.InputError, match="finite"):
        m.matrices(ks=float("nan"))
    with pytest.raises(ridesweep.InputError, match=r"\[lqr\]"):
        m.lqr()
    with pytest.raises(ridesweep.InputError, match="feedback law"):
        m.disk_margins()
    with pytest.raises(ridesweep.InputError, match="backend"):
        ridesweep.sweep(REPO / "sweeps" / "quarter-car-spring-damper.toml", backend="fast")
    with pytest.raises(ridesweep.InputError, match="rms would be infinite"):
        ridesweep.from_statespace(([[-1.0]], [[1.0]], [[1.0]], [[1.0]]), noises=[0])
    with pytest.raises(ridesweep.InputError):
        ridesweep.sweep({"title": "no axes", "model": str(MODELS / "quarter-car.toml")}, backend="cpu")
    with pytest.raises(TypeError):
        ridesweep.certify(REPO / "sweeps" / "quarter-car-spring-damper.toml", widht=1e-2)


def test_an_lqr_without_a_stabilising_solution_is_a_numerical_error(tmp_path, run_binary):
    """x' = x + 0 u: the unstable mode cannot be moved, the Riccati equation
    has no stabilising solution."""
    file = tmp_path / "unstabilisable.toml"
    file.write_text('[system]\nstates = ["x"]\ninputs = ["u"]\noutputs = ["x"]\n'
                    'A = [[1.0]]\nB = [[0.0]]\nC = [[1.0]]\n[lqr]\nQ = [[1.0]]\nR = [[1.0]]\n')
    m = ridesweep.load_model(file)
    with pytest.raises(ridesweep.NumericalError) as e:
        m.lqr()
    code, _, err = run_binary("design", "lqr", "--model", file)
    assert code == 3
    assert err.strip() == f"error: {e.value}"


def run_python(code, env=None, **kw):
    return subprocess.Popen([sys.executable, "-c", code], cwd=REPO, env={**os.environ, **(env or {})},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_a_missing_gpu_is_a_device_error():
    """No adapter of that name: `backend="gpu"` refuses (the CLI's exit 4)."""
    p = run_python(
        "import ridesweep\n"
        "try:\n"
        "    ridesweep.sweep('sweeps/quarter-car-spring-damper.toml', backend='gpu', progress=False)\n"
        "except ridesweep.DeviceError as e:\n"
        "    print('DeviceError:', e)\n",
        env={"WGPU_ADAPTER_NAME": "no-such-adapter-anywhere"},
    )
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert out.startswith("DeviceError:"), (out, err)


def test_ctrl_c_stops_a_sweep_with_keyboard_interrupt(tmp_path):
    """SIGINT while a long CPU sweep (10^9 points) runs: KeyboardInterrupt
    naming the output directory, which holds the checkpointed chunks."""
    out = tmp_path / "out"
    p = run_python(
        "import ridesweep, sys\n"
        "print('started', flush=True)\n"
        "try:\n"
        f"    ridesweep.sweep('sweeps/billion-eigen.toml', backend='cpu', out={str(out)!r}, progress=False)\n"
        "except KeyboardInterrupt as e:\n"
        "    print('KeyboardInterrupt', e, flush=True)\n"
        "    sys.exit(0)\n"
        "print('finished', flush=True)\n"
    )
    assert p.stdout.readline().strip() == "started"
    deadline = time.time() + 60
    while not (out / "checkpoint").exists() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(2.0)
    p.send_signal(signal.SIGINT)
    rest, err = p.communicate(timeout=300)  # a hang fails here
    assert rest.strip() == f"KeyboardInterrupt sweep interrupted: the completed chunks are stored in {out}", (rest, err)
    stored = [f for f in (out / "checkpoint").iterdir() if f.is_file()]
    assert stored, err
