"""Shared test helpers: the engine extension, scene builders, a run helper."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUNS = ROOT / "runs"


def engine():
    """The compiled extension; tests that need it skip only if the package is not built."""
    from asph import _engine
    return _engine


def scene_from(text: str):
    from asph.scene import Scene
    return Scene.from_text(text.replace(" / ", " /\n"))


def clean_mpi_env() -> dict[str, str]:
    """Environment for a child mpirun/asphpm: without the singleton's PMIx/ORTE variables
    (BUILD-NOTES.md), and allowed to run as root."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PMIX_", "OMPI_MCA_ess", "OMPI_MCA_orte", "OMPI_COMM_WORLD", "OMPI_FILE_LOCATION",
                                "OMPI_UNIVERSE", "OMPI_FIRST_RANKS", "OMPI_APP_CTX", "OMPI_NUM_APP_CTX",
                                "OMPI_MCA_pmix", "OMPI_ARGV", "OMPI_COMMAND"))}
    env["OMPI_ALLOW_RUN_AS_ROOT"] = "1"
    env["OMPI_ALLOW_RUN_AS_ROOT_CONFIRM"] = "1"
    env["OMPI_MCA_rmaps_base_oversubscribe"] = "1"
    return env


def asph_cli(*args: str, cwd: Path | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run the `asph` command line in a fresh process."""
    return subprocess.run([sys.executable, "-m", "asph", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=clean_mpi_env())


def asphpm_path() -> str | None:
    """The standalone program: beside this Python (an installed venv), on PATH, or in a
    development build directory.  In CI it must exist (a skip would hide a broken install)."""
    beside = Path(sys.executable).parent / "asphpm"
    if beside.exists():
        return str(beside)
    found = shutil.which("asphpm")
    if found:
        return found
    for candidate in (ROOT / "builddir" / "asphpm", ROOT / "build" / "cp311" / "asphpm"):
        if candidate.exists():
            return str(candidate)
    if os.environ.get("CI"):
        raise RuntimeError("asphpm is not installed beside the test interpreter")
    return None


@pytest.fixture
def tmp_out(tmp_path: Path) -> Path:
    return tmp_path / "out"


MPI_TESTS = ROOT / "tests" / "mpi"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """tests/mpi compares a run on N MPI ranks with the same run on one: on a single rank that
    is a comparison with itself, so there they skip (with the reason) rather than pass.  With
    ASPH_MPI_RANKS set (tools/test.sh sets it for its `mpirun -np 2` pass) a rank count other
    than that is an error, so the MPI pass cannot silently turn into skips."""
    mpi_items = [item for item in items if MPI_TESTS in Path(str(item.path)).parents]
    if not mpi_items:
        return
    from mpi4py import MPI
    size = MPI.COMM_WORLD.Get_size()
    wanted = os.environ.get("ASPH_MPI_RANKS")
    if wanted and size != int(wanted):
        raise pytest.UsageError(f"ASPH_MPI_RANKS = {wanted} but MPI.COMM_WORLD has {size} rank(s): "
                                f"run tests/mpi under `mpirun -np {wanted}`")
    skip = pytest.mark.skip(reason="tests/mpi compare N MPI ranks with one; on a single rank that is a "
                                   "comparison with itself: run them under `mpirun -np 2` (bash tools/test.sh does)")
    for item in mpi_items:
        item.add_marker(pytest.mark.mpi)
        if size < 2:
            item.add_marker(skip)
