"""Shared fixtures: the repository root (the shipped models and sweeps) and
the ridesweep binary the package is compared with (RIDESWEEP_BIN, else the
repository's target/release/ridesweep; missing is a failure, not a skip)."""
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MODELS = REPO / "sweeps" / "models"


@pytest.fixture(scope="session")
def binary() -> Path:
    """The ridesweep binary built from this repository."""
    env = os.environ.get("RIDESWEEP_BIN")
    target = os.environ.get("CARGO_TARGET_DIR", str(REPO / "target"))
    path = (Path(env) if env else Path(target) / "release" / "ridesweep").resolve()
    assert path.exists(), (
        f"no ridesweep binary at {path}: run `cargo build --release` in {REPO} "
        "or set RIDESWEEP_BIN"
    )
    return path


@pytest.fixture(scope="session")
def run_binary(binary):
    """Run the binary from the repository root; returns (exit code, stdout, stderr)."""

    def run(*args):
        p = subprocess.run([str(binary), *map(str, args)], cwd=REPO, capture_output=True, text=True)
        return p.returncode, p.stdout, p.stderr

    return run
