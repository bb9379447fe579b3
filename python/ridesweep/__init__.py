"""ridesweep from Python: ride quality and robustness of linear vehicle and
control models.

The numbers are the ridesweep library's (Rust, f64 on the CPU; WGSL kernels
on a GPU for sweeps), the same as the ``ridesweep`` command line prints with
``--json``: every result here is that JSON as a dict, with eigenvalues as
complex numpy arrays and matrices as numpy arrays.

    >>> import ridesweep
    >>> car = ridesweep.load_model("sweeps/models/quarter-car.toml")
    >>> car.analyze()["rms"]                     # per output, in its unit
    >>> car.with_parameters(cs=2000.0).analyze()["eigenvalues"]
    >>> s = ridesweep.sweep("sweeps/quarter-car-spring-damper.toml", backend="cpu")
    >>> s.to_pandas()

Errors are exceptions with the command line's message: :class:`InputError`
(a ``ValueError``: a bad model or sweep file, naming the file, line and
entry), :class:`NumericalError` (an ``ArithmeticError``) and
:class:`DeviceError` (a ``RuntimeError``). The GIL is released while Rust
computes; Ctrl-C stops a sweep (its stored chunks kept) with
``KeyboardInterrupt``.

numpy is the only required dependency; python-control (``to_statespace``,
``from_statespace`` of a ``StateSpace``) and pandas (``Sweep.to_pandas``)
are used where installed.
"""
from __future__ import annotations

import csv
import json
import os
import re
import shutil
import tempfile
import weakref
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _native
from ._native import DeviceError, InputError, NumericalError

__version__: str = _native.__version__

__all__ = [
    "Model",
    "Sweep",
    "load_model",
    "from_statespace",
    "sweep",
    "certify",
    "worst_case",
    "design_robust",
    "InputError",
    "NumericalError",
    "DeviceError",
]

PathLike = Union[str, "os.PathLike[str]"]
SweepSpec = Union[PathLike, Mapping[str, Any]]


def _complex(values: Sequence[Mapping[str, float]]) -> np.ndarray:
    """``[{"re", "im"}]`` as a complex numpy array."""
    return np.array([complex(z["re"], z["im"]) for z in values], dtype=complex)


def _array(rows: Any) -> np.ndarray:
    """A list of rows as a float numpy array (``None``, JSON's NaN, as NaN)."""
    return np.array(
        [[np.nan if x is None else x for x in row] for row in rows], dtype=float
    )


class Model:
    """A linear time-invariant system in named parameters: a model file
    (``docs/model-files.md``), read with :func:`load_model` or built with
    :func:`from_statespace`.

    Conventions (MATLAB's and python-control's): x' = A x + B u + E w,
    y = C x + D u, feedback u = K x (closed loop A + BK, outputs C + DK),
    w unit-intensity white noise. Eigenvalues are in 1/``time_unit``.
    """

    __slots__ = ("_m",)

    def __init__(self, native: "_native.NativeModel") -> None:
        """Wrap a native model (use :func:`load_model` or :func:`from_statespace`)."""
        self._m = native

    @property
    def name(self) -> str:
        """The model's name (the file's ``name``, else the file)."""
        return self._m.name

    @property
    def source(self) -> str:
        """The file the model was read from (as errors name it)."""
        return self._m.source

    @property
    def time_unit(self) -> str:
        """The time unit of the equations ("s" unless the file says otherwise)."""
        return self._m.time_unit

    @property
    def seconds_per_unit(self) -> float:
        """The length of the time unit in seconds (1.0 for "s")."""
        return self._m.seconds_per_unit

    @property
    def parameters(self) -> Dict[str, float]:
        """The parameters and their nominal values, in the file's order."""
        return dict(self._m.parameters)

    @property
    def states(self) -> List[str]:
        """The state names (the columns of A)."""
        return self._m.states

    @property
    def inputs(self) -> List[str]:
        """The control input names (the columns of B and D)."""
        return self._m.inputs

    @property
    def noises(self) -> List[str]:
        """The unit-intensity white-noise input names (the columns of E)."""
        return self._m.noises

    @property
    def outputs(self) -> List[str]:
        """The output names (the rows of C)."""
        return self._m.outputs

    @property
    def output_units(self) -> Dict[str, str]:
        """Each output's unit ("" where the file gives none)."""
        return dict(zip(self._m.outputs, self._m.output_units))

    @property
    def control(self) -> str:
        """How the inputs are driven: "open loop", "feedback u = K x" or "LQR u = K x"."""
        return self._m.control

    def with_parameters(self, **values: float) -> "Model":
        """This model with new nominal values, e.g. ``m.with_parameters(ks=2e4)``.
        An unknown name or a value where the model is not valid raises
        :class:`InputError`."""
        return Model(self._m.with_parameters(_floats(values)))

    def matrices(self, **values: float) -> Dict[str, np.ndarray]:
        """The numeric matrices A, B, E, C, D and the gain K that
        :meth:`analyze` uses (an ``[lqr]`` law designed at these values;
        zeros for an open loop), at the nominal or the given parameter values."""
        raw = json.loads(self._m.matrices(_floats(values)))
        return {
            k: _array(v["data"]).reshape(v["rows"], v["cols"]) for k, v in raw.items()
        }

    def export(self, path: str, format: str = "npz", **values: float) -> None:
        """Write :meth:`matrices` with the names of states, inputs, noises and
        outputs and the parameter values to ``path``, as ``ridesweep export
        --model FILE --format json|npz`` does (atomically: a temporary file
        beside ``path``, then a rename). ``np.load(path)`` reads an npz."""
        self._m.export(_floats(values), str(path), format)

    def analyze(
        self, boundary: str = "reduced-comfort", exposure: str = "1h", **values: float
    ) -> Dict[str, Any]:
        """``ridesweep analyze --model FILE --json`` at the nominal or the
        given parameter values: ``eigenvalues`` (a complex array, 1/time_unit),
        ``modes``, ``stable``, and for a stable model with noises ``rms`` (per
        output, in its unit, by the Lyapunov equation), ``units`` and, for the
        acceleration outputs, ``iso2631`` (one-third-octave bands against the
        ISO 2631:1978 ``boundary`` for ``exposure``, and the W_k-weighted rms).
        An unstable model has ``stable`` False and no ``rms``."""
        r = json.loads(self._m.analyze(_floats(values), boundary, exposure))
        r["eigenvalues"] = _complex(r["eigenvalues"])
        if "gains" in r:
            r["gains"] = _array(r["gains"])
        return r

    def lqr(self, **values: float) -> Dict[str, Any]:
        """``ridesweep design lqr --model FILE --json``: the file's ``[lqr]``
        gain K (u = K x, K = -R^-1 (B^T P + N^T), an array), the Riccati
        solution P, its relative residual and the closed-loop eigenvalues
        (a complex array). A model without ``[lqr]`` raises :class:`InputError`."""
        r = json.loads(self._m.lqr(_floats(values)))
        r["gains"] = _array(r["gains"])
        r["riccati_solution"] = _array(r["riccati_solution"])
        r["closed_loop_eigenvalues"] = _complex(r["closed_loop_eigenvalues"])
        return r

    def disk_margins(self, skew: float = 0.0) -> Dict[str, Any]:
        """``ridesweep disk-margins --model FILE --skew SKEW --json``: the disk
        margin, disk-based gain margin (dB) and phase margin (deg) of each loop
        and of all loops at once, at the plant input and output (skew 0:
        balanced; 1: the sensitivity S; -1: the complementary T)."""
        return json.loads(self._m.disk_margins(float(skew)))

    def sensitivity(self, output: Optional[str] = None) -> Dict[str, Any]:
        """``ridesweep sensitivity --model FILE [--output NAME] --json``: the
        derivative of every eigenvalue, of the spectral abscissa and of the rms
        of ``output`` (default: the first acceleration output, else the first)
        with respect to every parameter and gain entry."""
        return json.loads(self._m.sensitivity(output))

    def margins(
        self, range: Tuple[float, float] = (0.0, 4.0), tol: float = 1e-6, steps: int = 1000
    ) -> Dict[str, Any]:
        """``ridesweep margins --model FILE --json``: the distance to the
        stability boundary along every parameter and gain entry, both
        directions, ranked (``range``: the scale factors searched)."""
        lo, hi = range
        return json.loads(self._m.margins(float(lo), float(hi), float(tol), int(steps)))

    def to_toml(self) -> str:
        """The model as a model file's text (the CLI reads it: ``ridesweep
        analyze --model FILE``); numbers are written so they read back exactly."""
        return self._m.to_toml()

    def to_statespace(self, closed_loop: bool = True, **values: float) -> Any:
        """A python-control ``StateSpace`` at the nominal or given values, with
        inputs ``inputs + noises`` and named states and outputs. With
        ``closed_loop`` the feedback is closed, u = K x + v: A + BK, [B E],
        C + DK, [D 0] (v the input named as u); else A, [B E], C, [D 0].
        Time is in the model's ``time_unit`` (``seconds_per_unit`` s)."""
        control = _import_control("Model.to_statespace")
        m = self.matrices(**values)
        a, c = m["A"], m["C"]
        if closed_loop:
            a, c = a + m["B"] @ m["K"], c + m["D"] @ m["K"]
        b = np.hstack([m["B"], m["E"]])
        d = np.hstack([m["D"], np.zeros((c.shape[0], m["E"].shape[1]))])
        return control.ss(
            a,
            b,
            c,
            d,
            states=self.states,
            inputs=self.inputs + self.noises,
            outputs=self.outputs,
            name=_name(self.name),
        )

    def __repr__(self) -> str:
        """One line: name, sizes and control law."""
        return repr(self._m)


def _floats(values: Mapping[str, Any]) -> Dict[str, float]:
    """Parameter values as floats (a non-number raises :class:`InputError`)."""
    out = {}
    for k, v in values.items():
        try:
            out[k] = float(v)
        except (TypeError, ValueError):
            raise InputError(f"{k} = {v!r}: give a number") from None
    return out


def _import_control(what: str) -> Any:
    """python-control, or an ImportError that says what needs it."""
    try:
        import control
    except ImportError as e:
        raise ImportError(f"{what} needs python-control: pip install control") from e
    return control


_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _name(s: str) -> str:
    """``s`` as a model-file name (letters, digits and _)."""
    t = re.sub(r"[^A-Za-z0-9_]+", "_", s).strip("_")
    return t if _NAME.match(t) else f"_{t}"


def _names(given: Optional[Sequence[str]], n: int, prefix: str) -> List[str]:
    """``n`` usable, distinct names from ``given`` (python-control labels such
    as ``u[0]`` become ``u_0``), else ``prefix1 ... prefixN``."""
    if given is not None and len(given) == n:
        names = [_name(str(s)) for s in given]
        if len(set(names)) == n:
            return names
    return [f"{prefix}{i + 1}" for i in range(n)]


def load_model(path: PathLike) -> Model:
    """Read and validate a model file (``docs/model-files.md``); a bad file
    raises :class:`InputError` naming the file, line and entry."""
    return Model(_native.NativeModel.load(os.fspath(path)))


def from_statespace(
    sys: Any,
    noises: Sequence[int] = (),
    name: str = "statespace",
) -> Model:
    """A continuous-time python-control ``StateSpace`` (or a tuple
    ``(A, B, C, D)`` of arrays) as an open-loop model. ``noises`` are the
    indices of the inputs that are unit-intensity white noises (their columns
    of D must be zero, else their rms would be infinite: :class:`InputError`);
    the other inputs are control inputs. States, inputs and outputs keep
    python-control's labels where it has them (``u[0]`` becomes ``u_0``)."""
    labels: Dict[str, Optional[Sequence[str]]] = {"x": None, "u": None, "y": None}
    if isinstance(sys, (tuple, list)):
        if len(sys) != 4:
            raise InputError("from_statespace: give a StateSpace or (A, B, C, D)")
        a, b, c, d = (np.atleast_2d(np.asarray(x, dtype=float)) for x in sys)
    else:
        if getattr(sys, "dt", 0) not in (0, None):
            raise InputError(
                f"from_statespace: {name} is discrete-time (dt = {sys.dt}); give a continuous-time system"
            )
        a, b, c, d = (np.atleast_2d(np.asarray(getattr(sys, k), dtype=float)) for k in "ABCD")
        labels = {
            "x": getattr(sys, "state_labels", None),
            "u": getattr(sys, "input_labels", None),
            "y": getattr(sys, "output_labels", None),
        }
    n, m, o = a.shape[0], b.shape[1], c.shape[0]
    if a.shape != (n, n) or b.shape[0] != n or c.shape[1] != n or d.shape != (o, m):
        raise InputError(
            f"from_statespace: shapes A {a.shape}, B {b.shape}, C {c.shape}, D {d.shape} do not fit together"
        )
    w = sorted(set(int(i) for i in noises))
    if any(i < 0 or i >= m for i in w):
        raise InputError(f"from_statespace: noises {list(noises)}: the inputs are 0..{m - 1}")
    ctrl = [j for j in range(m) if j not in w]
    u_names = _names(labels["u"], m, "u")
    for j in w:
        if np.any(d[:, j] != 0):
            i = int(np.flatnonzero(d[:, j])[0])
            raise InputError(
                f"from_statespace: noise input {j} ({u_names[j]}) feeds output {i} directly "
                f"(D[{i}, {j}] = {d[i, j]}): its rms would be infinite; filter the noise through a state instead"
            )
    native = _native.NativeModel.from_matrices(
        name,
        a.tolist(),
        b[:, ctrl].tolist(),
        b[:, w].tolist(),
        c.tolist(),
        d[:, ctrl].tolist(),
        _names(labels["x"], n, "x"),
        [u_names[j] for j in ctrl],
        [u_names[j] for j in w],
        _names(labels["y"], o, "y"),
    )
    return Model(native)


def _sweep_text(spec: Mapping[str, Any]) -> str:
    """A sweep given as a dict, as a sweep file's text; its ``model`` and
    ``vehicle`` paths taken from the current directory."""
    d = dict(spec)
    for key in ("model", "vehicle"):
        if isinstance(d.get(key), (str, os.PathLike)):
            d[key] = os.path.abspath(os.fspath(d[key]))
    return _native.sweep_toml(json.dumps(d))


class Sweep:
    """A finished sweep: its ``summary`` (``summary.json`` as a dict), the
    output directory ``out``, and the points file's ``columns``."""

    def __init__(self, result: Dict[str, Any]) -> None:
        """Wrap the native sweep's result (use :func:`sweep`)."""
        self._result = result
        self._columns: Optional[Dict[str, np.ndarray]] = None

    @property
    def summary(self) -> Dict[str, Any]:
        """``summary.json``: points, stable fraction, worst point, boundaries, backend."""
        return self._result["summary"]

    @property
    def out(self) -> Path:
        """The output directory (a temporary one, removed with this object,
        when :func:`sweep` was given no ``out``)."""
        return Path(self._result["out"])

    @property
    def files(self) -> List[str]:
        """The points files written (not ``summary.json``)."""
        return list(self._result["written"])

    @property
    def notes(self) -> List[str]:
        """What the run said that is not an error (a fallback to the CPU, ...)."""
        return list(self._result["notes"])

    @property
    def columns(self) -> Dict[str, np.ndarray]:
        """The points file's columns by name (one value per point, float; an
        empty cell, a NaN, as NaN), read from ``points.npy`` or ``points.csv``.
        Empty when the sweep wrote reductions only."""
        if self._columns is None:
            self._columns = _read_points(self.out)
        return self._columns

    def to_pandas(self) -> Any:
        """The columns as a pandas DataFrame (needs pandas)."""
        try:
            import pandas
        except ImportError as e:
            raise ImportError("Sweep.to_pandas needs pandas: pip install pandas") from e
        return pandas.DataFrame(self.columns)

    def __repr__(self) -> str:
        """One line: title, points, stable fraction, where."""
        s = self.summary
        return (
            f"<ridesweep.Sweep {s.get('title')!r}: {s.get('evaluated')} points, "
            f"stable fraction {s.get('stable_fraction')}, in {self.out}>"
        )


def _read_points(out: Path) -> Dict[str, np.ndarray]:
    """The points of a sweep's output directory, column by column."""
    npy, cols = out / "points.npy", out / "columns.json"
    if npy.exists() and cols.exists():
        names = json.loads(cols.read_text())
        if isinstance(names, dict):
            names = names.get("columns", names)
        names = [c["name"] if isinstance(c, dict) else c for c in names]
        data = np.load(npy)
        return {n: np.asarray(data[:, i], dtype=float) for i, n in enumerate(names)}
    path = out / "points.csv"
    if not path.exists():
        return {}
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader)
        rows = [[float(x) if x != "" else np.nan for x in row] for row in reader]
    data = np.array(rows, dtype=float).reshape(len(rows), len(header))
    return {n: data[:, i].copy() for i, n in enumerate(header)}


def sweep(
    path_or_dict: SweepSpec,
    backend: str = "auto",
    precision: str = "auto",
    out: Optional[PathLike] = None,
    progress: bool = True,
) -> Sweep:
    """Run a sweep file (or a dict with a sweep file's keys) as ``ridesweep
    sweep FILE --out OUT --no-maps`` does: ``backend`` "auto", "gpu" or
    "cpu"; ``precision`` "auto", "f32" or "f64"; ``out`` the output
    directory (default: a temporary one, removed with the returned
    :class:`Sweep`); ``progress`` draws a bar on stderr. Ctrl-C stops it after
    the chunks in flight and raises ``KeyboardInterrupt`` naming the
    directory that holds the completed chunks (kept, a temporary one too)."""
    base = tempfile.mkdtemp(prefix="ridesweep-")
    if isinstance(path_or_dict, Mapping):
        file = os.path.join(base, "sweep.toml")
        with open(file, "w") as f:
            f.write(_sweep_text(path_or_dict))
    else:
        file = os.fspath(path_or_dict)
    target = os.path.join(base, "out") if out is None else os.fspath(out)
    try:
        result = json.loads(_native.sweep(file, target, backend, precision, bool(progress)))
    except KeyboardInterrupt:
        # The completed chunks stay where they are (a temporary directory too).
        raise KeyboardInterrupt(
            f"sweep interrupted: the completed chunks are stored in {target}"
        ) from None
    except BaseException:
        shutil.rmtree(base, ignore_errors=True)
        raise
    done = Sweep(result)
    weakref.finalize(done, shutil.rmtree, base, True)
    return done


def _plan_source(path_or_dict: SweepSpec) -> Tuple[Optional[str], Optional[str]]:
    """(file, None) for a path, (None, text) for a dict."""
    if isinstance(path_or_dict, Mapping):
        return None, _sweep_text(path_or_dict)
    return os.fspath(path_or_dict), None


def certify(
    path_or_dict: SweepSpec,
    *,
    width: float = 1e-3,
    max_scale: float = 2.0,
    time_limit: Optional[float] = None,
    max_boxes: int = 100_000_000,
    backend: str = "auto",
    ride: bool = False,
    outputs: Optional[List[str]] = None,
    gap: float = 1e-2,
    ride_time_limit: Optional[float] = None,
    ride_max_boxes: int = 20_000,
) -> Dict[str, Any]:
    """``ridesweep certify --sweep FILE --json``: a proof that every point of
    a grid sweep's box is stable, or a confirmed counterexample, and the
    certified margin [lower, upper] (x the box's half-widths). The options
    are the command's (``--width``, ``--max-scale``, ``--time-limit`` in s,
    ``--max-boxes``, ``--backend`` auto|gpu|cpu). With ``ride=True``
    (``--ride``), the result's ``"ride"`` holds the certified worst-case rms
    of each output (``outputs``: names; default all) and the cost, each as
    [lower, upper] to the relative ``gap``, each interval stopped after
    ``ride_time_limit`` s or ``ride_max_boxes`` sub-boxes; ``None`` when the
    box is not proven stable."""
    file, text = _plan_source(path_or_dict)
    ride_request = None
    if ride:
        ride_request = {
            "outputs": list(outputs or []),
            "gap": float(gap),
            "time_limit": None if ride_time_limit is None else float(ride_time_limit),
            "max_boxes": int(ride_max_boxes),
        }
    elif outputs is not None or ride_time_limit is not None:
        raise InputError("outputs= and ride_time_limit= apply only with ride=True")
    return json.loads(
        _native.certify(
            file, text, float(width), float(max_scale),
            None if time_limit is None else float(time_limit), int(max_boxes), backend,
            ride_request,
        )
    )


def worst_case(
    path_or_dict: SweepSpec,
    *,
    metric: str = "spectral_abscissa",
    backend: str = "auto",
    precision: str = "auto",
    steps: int = 32,
    seeds: int = 4,
    max_iters: int = 400,
) -> Dict[str, Any]:
    """``ridesweep worst-case --sweep FILE --json``: the worst point of a grid
    sweep's box (``metric`` "spectral_abscissa" or "iso_margin"), from a
    coarse grid on ``backend`` refined by Nelder-Mead on the CPU model."""
    file, text = _plan_source(path_or_dict)
    return json.loads(
        _native.worst_case(
            file, text, metric, backend, precision, int(steps), int(seeds), int(max_iters)
        )
    )


def design_robust(
    path_or_dict: SweepSpec,
    *,
    method: str = "tuned",
    gap: float = 1e-2,
    ride_time_limit: Optional[float] = 60.0,
    ride_max_boxes: int = 20_000,
    tune_time_limit: float = 300.0,
    backend: str = "auto",
) -> Dict[str, Any]:
    """``ridesweep design robust --sweep FILE --json``: a state feedback
    u = K x for the grid sweep's box of plant uncertainty, and its
    certification beside the model's own design (``"baseline"``).

    ``method`` is ``"tuned"`` (the worst-case ``[lqr]`` cost over the box's
    corners and samples minimised over the gain's free entries) or
    ``"lmi"`` (the convex guaranteed-cost design over the vertices; its
    optimum is ``"lmi_bound"``). Each design's ``"cost"`` and ``"rms"`` are
    certified intervals [lower, upper] over the box (lower: the value at a
    real point; upper: a proof) to the relative ``gap``, each stopped after
    ``ride_time_limit`` s (``None``: no limit) or ``ride_max_boxes``
    sub-boxes; ``"margin"`` is the certified stability margin (x the box).
    ``tune_time_limit`` (s) bounds the tuning; ``backend`` (auto|gpu|cpu)
    runs the tuning's batched evaluations. The design as a model or vehicle
    file: the command's ``--out FILE``."""
    file, text = _plan_source(path_or_dict)
    return json.loads(
        _native.design_robust(
            file, text, method, float(gap),
            None if ride_time_limit is None else float(ride_time_limit),
            int(ride_max_boxes), float(tune_time_limit), backend,
        )
    )
