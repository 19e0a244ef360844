"""The two drivers give the same particles: `asph run` (Python driving the engine) and
`asphpm` (the standalone program reading the IC file that `asph ic` wrote), on one rank
and under `mpirun -np 2`."""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from asph.snapshot import read_snapshot

from conftest import RUNS, asph_cli, asphpm_path, clean_mpi_env

SETTINGS = ["--set", "time.outputs=0.01, 0.02", "--set", "time.t_end=0.02"]


def python_run(tmp_path: Path, scene: str, extra: tuple[str, ...] = ()) -> Path:
    out = tmp_path / "python"
    proc = asph_cli("run", str(RUNS / f"{scene}.nml"), "--out", str(out), "--no-figure", "--no-progress", *SETTINGS,
                    *extra)
    assert proc.returncode == 0, proc.stderr
    return out


def standalone_run(tmp_path: Path, ranks: int, scene: str, extra: tuple[str, ...] = ()) -> Path:
    exe = asphpm_path()
    if exe is None:
        pytest.skip("asphpm is not built (pip install . puts it on PATH)")
    out = tmp_path / f"asphpm{ranks}"
    proc = asph_cli("ic", str(RUNS / f"{scene}.nml"), "--out", str(out), *SETTINGS, *extra)
    assert proc.returncode == 0, proc.stderr
    cmd = [exe, str(out / "scene.nml"), "--out", str(out)]
    if ranks > 1:
        cmd = ["mpirun", "-np", str(ranks), *cmd]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=clean_mpi_env())
    assert proc.returncode == 0, proc.stderr + proc.stdout
    return out


@pytest.mark.parametrize("scene,ranks,rtol", [("sod1d", 1, 0.0), ("sod1d", 2, 1e-12), ("sod1d_asph", 1, 0.0)])
def test_asphpm_matches_the_python_driver(tmp_path: Path, scene: str, ranks: int, rtol: float) -> None:
    # one rank: the same engine on the same doubles, bit for bit; two ranks: the pair
    # sums visit halo copies in another order (slab decomposition), equal to round-off
    py_out = python_run(tmp_path, scene)
    pm_out = standalone_run(tmp_path, ranks, scene)
    for k in (0, 1):
        a = read_snapshot(py_out / f"snap_{k:03d}.h5")
        b = read_snapshot(pm_out / f"snap_{k:03d}.h5")
        assert a.time == b.time
        assert a.steps == b.steps > 0          # /Header StepCount from both writers
        assert a.scene_text == b.scene_text
        assert set(a.gas) == set(b.gas)
        for name in sorted(a.gas):
            x, y = np.asarray(a.gas[name]), np.asarray(b.gas[name])
            assert x.shape == y.shape, name
            scale = np.abs(x).max()
            assert np.abs(x - y).max() <= rtol * scale, name


def test_asphpm_matches_the_python_driver_with_time_bins(tmp_path: Path) -> None:
    # timestep = 'bins': the same engine, bit for bit, and both writers store the bins
    # (PartType0/TimeBin) and their histogram (/Code TimeBinHistogramGas) alike
    bins = ("--set", "time.timestep='bins'")
    py_out = python_run(tmp_path, "sod1d_asph", bins)
    pm_out = standalone_run(tmp_path, 1, "sod1d_asph", bins)
    for k in (0, 1):
        a = read_snapshot(py_out / f"snap_{k:03d}.h5")
        b = read_snapshot(pm_out / f"snap_{k:03d}.h5")
        assert a.time == b.time
        assert set(a.gas) == set(b.gas) and "TimeBin" in a.gas
        for name in sorted(a.gas):
            assert np.array_equal(np.asarray(a.gas[name]), np.asarray(b.gas[name])), name
        hist_a, hist_b = np.asarray(a.code["TimeBinHistogramGas"]), np.asarray(b.code["TimeBinHistogramGas"])
        assert np.array_equal(hist_a, hist_b)
        assert hist_a.sum() == np.asarray(a.gas["Masses"]).size
        assert np.array_equal(np.bincount(np.asarray(a.gas["TimeBin"]), minlength=hist_a.size), hist_a)
