"""A PM scene through both drivers and on several ranks: `asph run` (one rank and under
`mpirun -np 2`) and the standalone `asphpm` (one rank and `mpirun -np 4`, on the IC file
that `asph ic` wrote) give the same dark matter to 1e-12 relative, and the one-rank runs
of the two drivers agree bit for bit."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from asph.snapshot import read_snapshot

from conftest import RUNS, asph_cli, asphpm_path, clean_mpi_env

SCENE = RUNS / "zeldovich_dm2d_tilted.nml"
SETTINGS = ["--set", "zeldovich.n_side=32", "--set", "pm.n_mesh=64",
            "--set", "time.outputs=0.05, 0.07142857142857142", "--set", "time.t_end=0.07142857142857142"]


def run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=clean_mpi_env())
    assert proc.returncode == 0, proc.stderr + proc.stdout


def test_pm_scene_agrees_across_drivers_and_ranks(tmp_path: Path) -> None:
    exe = asphpm_path()
    if exe is None:
        pytest.skip("asphpm is not built (pip install . puts it on PATH)")
    py1 = tmp_path / "py1"
    proc = asph_cli("run", str(SCENE), "--out", str(py1), "--no-figure", "--no-progress", *SETTINGS)
    assert proc.returncode == 0, proc.stderr
    py2 = tmp_path / "py2"
    run(["mpirun", "-np", "2", sys.executable, "-m", "asph", "run", str(SCENE), "--out", str(py2), "--no-figure",
         "--no-progress", *SETTINGS])
    outs = {"py1": py1, "py2": py2}
    for ranks in (1, 4):
        out = tmp_path / f"asphpm{ranks}"
        proc = asph_cli("ic", str(SCENE), "--out", str(out), *SETTINGS)
        assert proc.returncode == 0, proc.stderr
        cmd = [exe, str(out / "scene.nml"), "--out", str(out)]
        run(cmd if ranks == 1 else ["mpirun", "-np", str(ranks), *cmd])
        outs[f"asphpm{ranks}"] = out
    for k in (0, 1):
        ref = read_snapshot(py1 / f"snap_{k:03d}.h5")
        assert ref.time == [0.05, 0.07142857142857142][k] and ref.cosmology is not None
        for label, out in outs.items():
            snap = read_snapshot(out / f"snap_{k:03d}.h5")
            assert snap.time == ref.time and snap.header["Redshift"] == ref.header["Redshift"]
            assert not snap.gas and snap.header["NumPart_ThisFile"][1] == 32**2
            rtol = 0.0 if label in ("py1", "asphpm1") else 1e-12
            for name in ("Coordinates", "Velocities", "Masses", "ParticleIDs"):
                a, b = np.asarray(snap.dm[name]), np.asarray(ref.dm[name])
                assert np.abs(a - b).max() <= rtol * np.abs(b).max(), (label, name)
