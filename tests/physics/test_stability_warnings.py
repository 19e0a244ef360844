"""Nothing silent, the non-fatal half (issue 14): a run reports its anomalies as warnings,
counted per kind and rate-limited, on stderr and in every snapshot's /Code WarningCount and
Warnings (both writers); and the time bins stop on a collapsing step like the global step.
Part of the stability suite (docs/stability.md)."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from asph import FortranError
from asph.driver import Run
from asph.scene import Scene
from asph.snapshot import read_snapshot

from conftest import RUNS, asph_cli

pytestmark = pytest.mark.stability


def cli_run(tmp_path: Path, scene: str, *sets: str) -> subprocess.CompletedProcess:
    args = [a for s in sets for a in ("--set", s)]
    return asph_cli("run", str(RUNS / scene), "--out", str(tmp_path / "out"), "--no-figure", "--no-progress", *args)


def test_a_run_slower_than_its_start_predicted_warns(tmp_path: Path) -> None:
    # Noh against a wall (3507 steps): its first 16 steps project 1545 steps to t = 0.6,
    # the pace after the shock forms up to 5598 (3.6x; measured, docs/stability.md).  A
    # slow_factor of 2 warns, rate-limited (occurrences 1, 2, 3, 10, 100, 1000 printed)
    proc = cli_run(tmp_path, "noh1d_wall.nml", "time.slow_factor=2")
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("asph: warning:")]
    assert 4 <= len(lines) <= 8, lines
    assert "a shrinking timestep" in lines[0] and "its first steps predicted" in lines[0]
    assert "limited by the courant criterion of particle id" in lines[0]
    snap = read_snapshot(tmp_path / "out" / "snap_000.h5")
    count = snap.code["WarningCount"]
    assert count > 100                           # every step past 2x is counted, few printed
    (summary,) = snap.code["Warnings"]
    assert summary.startswith(f"slow run: {count} times (steps ")


def test_a_normal_run_has_no_warnings() -> None:
    # the same run at the default slow_factor (100): a pace 3.6x its start's is no anomaly
    # (the shock suite measures 1.0-3.6x; docs/stability.md)
    scene = Scene.read(RUNS / "noh1d_wall.nml", ["noh.n_side=100"])
    run = Run(scene)
    seen: list[str] = []
    run.sim.on_warning = seen.append
    run.sim.evolve_to(0.6)
    assert run.sim.warnings() == (0, []) and seen == []
    assert run._code()["Warnings"] == "none"
    run.close()


def test_a_step_budget_that_will_not_be_met_warns_early(tmp_path: Path) -> None:
    # Sod takes 1284 steps to t = 0.2: with max_steps = 300 the pace of its first 16 steps
    # already says so (projected 1338), 285 steps before the run stops on its budget
    proc = cli_run(tmp_path, "sod1d.nml", "time.max_steps=300")
    assert proc.returncode == 3, proc.stderr
    first = proc.stderr.index("asph: warning: step 16 ")
    assert "beyond &time max_steps = 300 (it will stop there)" in proc.stderr[first:].splitlines()[0]
    assert first < proc.stderr.index("asph: error: step 301 ")
    crash = read_snapshot(tmp_path / "out" / "snap_crash.h5")
    assert crash.code["CrashDump"] == 1 and crash.code["Warnings"][0].startswith("step budget: ")


def test_kernels_at_a_clamp_warn_below_the_error_threshold(tmp_path: Path) -> None:
    # ASPH Sod with h_max = 0.01: the 100 right-state particles want h = 1.2e-2 and ~98 of
    # 900 (11 %) sit at h_max: above the warning's 10 %, below the error's 50 %
    proc = cli_run(tmp_path, "sod1d_asph.nml", "asph.h_max=0.01", "time.outputs=0.05", "time.t_end=0.05")
    assert proc.returncode == 0, proc.stderr
    assert "asph: warning: step 1 (" in proc.stderr
    assert "of 900 gas particles have a principal length at a clamp" in proc.stderr
    snap = read_snapshot(tmp_path / "out" / "snap_000.h5")
    assert snap.code["Warnings"][0].startswith("kernels at a clamp: ")


def test_asphpm_prints_and_stores_the_same_warnings(tmp_path: Path) -> None:
    from conftest import asphpm_path, clean_mpi_env
    exe = asphpm_path()
    if exe is None:
        pytest.skip("asphpm is not built")
    out = tmp_path / "pm"
    sets = ["--set", "time.max_steps=300"]
    assert asph_cli("ic", str(RUNS / "sod1d.nml"), "--out", str(out), *sets).returncode == 0
    proc = subprocess.run([exe, str(out / "scene.nml"), "--out", str(out)], capture_output=True, text=True,
                          timeout=300, env=clean_mpi_env())
    assert proc.returncode == 3, proc.stderr
    assert "asphpm: warning: step 16 (" in proc.stderr and "beyond &time max_steps = 300" in proc.stderr
    crash = read_snapshot(out / "snap_crash.h5")
    assert crash.code["Driver"] == "asphpm" and crash.code["WarningCount"] == 285
    assert crash.code["Warnings"][0].startswith("step budget: 285 times (steps 16-300)")


def test_the_time_bins_stop_on_a_step_below_the_floor() -> None:
    # Sod's courant step (4.9e-4 on the bins' first block) is below a floor of 1e-2 of the
    # interval 0.2: the bins stop at their first step, naming the particle and criterion
    scene = Scene.read(RUNS / "sod1d.nml", ["time.timestep='bins'", "time.dt_min_fraction=0.01",
                                            "time.outputs=0.2"])
    run = Run(scene)
    with pytest.raises(FortranError) as info:
        run.sim.evolve_to(0.2)
    err = info.value
    assert err.code == 3 and err.step == 1 and err.criterion == "courant" and err.quantity == "timestep"
    assert f"gas particle id {err.particle} needs dt = " in str(err)
    assert "below the floor 2.0000E-003" in str(err) and "a collapsing timestep" in str(err)
    assert err.dt < 2e-3
    run.close()


def test_a_bad_slow_factor_is_refused(tmp_path: Path) -> None:
    proc = cli_run(tmp_path, "sod1d.nml", "time.slow_factor=-1")
    assert proc.returncode == 2 and "slow_factor must be >= 0" in proc.stderr


@pytest.mark.parametrize("h_factor,compression,warns", [(1.2, 4, True), (2.0, 4, False), (0.9, 1, False)])
def test_an_isotropic_kernel_too_thin_across_a_compressed_axis_warns(h_factor: float, compression: int,
                                                                      warns: bool) -> None:
    # the static lattice of docs/stability.md (spacing Delta/C x Delta, at rest): its kernel's
    # second moment along y over the continuum's h^2/2 is 0.550 at h_factor 1.2 and C = 4
    # (h/Delta_y = 0.58: unstable, v grows ~e^60t from round-off), 0.995 at 2.0 (stable),
    # 0.988 on the isotropic lattice at the h_factor floor 0.9; the warning's bound is 0.8
    from asph.stability import static_lattice
    row = static_lattice(h_factor, compression, times=(0.1,))[0]
    total, kinds = row["warnings"]
    if warns:
        assert total >= 2 and kinds[0].startswith("kernel under-sampled: ")
        assert "2304 of 2304 gas particles" in kinds[0] and ", 0.550)" in kinds[0]
    else:
        assert total == 0
