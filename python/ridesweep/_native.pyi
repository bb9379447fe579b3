"""Type stub of the native module ``ridesweep._native`` (python/src/*.rs).
Its calls return the ridesweep commands' JSON as text; ``ridesweep``
(``__init__.py``) turns it into dicts and numpy arrays."""
from typing import Any, Dict, List, Optional, Tuple

__version__: str

class InputError(ValueError):
    """A model file, sweep file or option is refused; the message names the file, line and entry to fix."""

class NumericalError(ArithmeticError):
    """A numerical failure: no convergence, no stabilising solution, an unstable design where a stable one is needed."""

class DeviceError(RuntimeError):
    """The GPU (or its driver) failed or cannot do what was asked."""

class NativeModel:
    """A validated model file."""

    @staticmethod
    def load(path: str) -> "NativeModel":
        """Read and validate a model file."""
    @staticmethod
    def from_toml(text: str, origin: str) -> "NativeModel":
        """Parse and validate a model file's text; ``origin`` names it in errors."""
    @staticmethod
    def from_matrices(
        name: str,
        a: List[List[float]],
        b: List[List[float]],
        e: List[List[float]],
        c: List[List[float]],
        d: List[List[float]],
        states: List[str],
        inputs: List[str],
        noises: List[str],
        outputs: List[str],
    ) -> "NativeModel":
        """An open-loop model x' = A x + B u + E w, y = C x + D u, time in s."""
    @property
    def name(self) -> str: ...
    @property
    def source(self) -> str: ...
    @property
    def time_unit(self) -> str: ...
    @property
    def seconds_per_unit(self) -> float: ...
    @property
    def parameters(self) -> List[Tuple[str, float]]: ...
    @property
    def states(self) -> List[str]: ...
    @property
    def inputs(self) -> List[str]: ...
    @property
    def noises(self) -> List[str]: ...
    @property
    def outputs(self) -> List[str]: ...
    @property
    def output_units(self) -> List[str]: ...
    @property
    def control(self) -> str: ...
    def with_parameters(self, values: Dict[str, float]) -> "NativeModel":
        """This model with new nominal values."""
    def to_toml(self) -> str:
        """The model file's text."""
    def matrices(self, values: Dict[str, float]) -> str:
        """JSON {A, B, E, C, D, K: {rows, cols, data}}."""
    def export(self, values: Dict[str, float], path: str, format: str) -> None:
        """``ridesweep export``: the matrices and names as json or npz at path."""
    def analyze(self, values: Dict[str, float], boundary: str, exposure: str) -> str:
        """``analyze --model --json``."""
    def lqr(self, values: Dict[str, float]) -> str:
        """``design lqr --model --json``."""
    def disk_margins(self, skew: float) -> str:
        """``disk-margins --model --json``."""
    def sensitivity(self, output: Optional[str] = None) -> str:
        """``sensitivity --model --json`` (without ``files``)."""
    def margins(self, lo: float, hi: float, tol: float, steps: int) -> str:
        """``margins --model --json``."""

def sweep(file: str, out: Optional[str], backend: str, precision: str, progress: bool) -> str:
    """Run a sweep file; JSON {summary, out, written, interrupted, notes}."""

def certify(
    file: Optional[str],
    text: Optional[str],
    width: float,
    max_scale: float,
    time_limit: Optional[float],
    max_boxes: int,
    backend: str,
    ride: Optional[Dict[str, Any]],
) -> str:
    """``certify --sweep --json`` (with ``--ride`` when ``ride`` is given:
    ``{"outputs", "gap", "time_limit", "max_boxes"}``)."""

def worst_case(
    file: Optional[str],
    text: Optional[str],
    metric: str,
    backend: str,
    precision: str,
    steps: int,
    seeds: int,
    max_iters: int,
) -> str:
    """``worst-case --sweep --json``."""

def design_robust(
    file: Optional[str],
    text: Optional[str],
    method: str,
    gap: float,
    ride_time_limit: Optional[float],
    ride_max_boxes: int,
    tune_time_limit: float,
    backend: str,
) -> str:
    """``design robust --sweep --json``."""

def sweep_toml(json_text: str) -> str:
    """A sweep dict (as JSON) as a sweep file's TOML text."""
