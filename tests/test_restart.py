"""Checkpoints and restarts of the standalone program, tested the hard way (docs/restart.md).

The truth is the run that was not interrupted: a run killed (SIGKILL at random moments,
and in the middle of a checkpoint write through the test hook) and restarted until it
ends must write the same final snapshot, bit for bit on the same rank count (h5py arrays
equal), to round-off on another rank count.  Corrupt checkpoints and changed scenes are
refused with the documented exit codes.
"""
from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import RUNS, asph_cli, asphpm_path, clean_mpi_env

STOPPED = 75          # asphpm's exit code after SIGTERM/SIGINT and a checkpoint

# The 1D pancake of Paper I (ASPH, shock tracking, sheet gravity, EdS) at N = 64 through
# shell crossing to a/a_c = 1.5: 1219 steps, ~0.5 s on one rank.
PANCAKE1D = ("pancake1d", ["--set", "zeldovich.n_side=64"])
# The 2D tilted pancake (ASPH, PM gravity) at 16^2 particles on a 32^2 mesh to a = 0.1:
# 104 steps, ~0.5 s.
PANCAKE2D = ("pancake2d_tilted", ["--set", "zeldovich.n_side=16", "--set", "pm.n_mesh=32",
                                  "--set", "time.t_end=0.1", "--set", "time.outputs=0.07142857142857142, 0.1"])
# The small HDM universe (Gaussian random field, dark matter and gas, PM, EdS) shrunk to
# 64^2 dark matter (256 gas) on a 64^2 mesh, to a = 0.2: 81 steps, ~0.7 s.
HDM2D = ("hdm2d_small", ["--set", "gaussian_field.n_side=64", "--set", "gaussian_field.n_max=64",
                         "--set", "pm.n_mesh=64", "--set", "time.t_end=0.2", "--set", "time.outputs=0.1, 0.2"])


def exe() -> str:
    path = asphpm_path()
    if path is None:
        pytest.skip("asphpm is not built (pip install . puts it on PATH)")
    return path


_IC_CACHE: dict[tuple[str, ...], Path] = {}


def make_ic(out: Path, scene: tuple[str, list[str]], *extra: str) -> Path:
    """`asph ic` of the scene into out (made once per scene, then copied: the Python
    start-up is most of a run's cost here); `extra`: `&output` settings, written into the
    resolved scene."""
    name, settings = scene
    key = (name, *settings)
    if key not in _IC_CACHE or not _IC_CACHE[key].exists():
        made = out.parent / f"ic-{name}"
        proc = asph_cli("ic", str(RUNS / f"{name}.nml"), "--out", str(made), *settings)
        assert proc.returncode == 0, proc.stderr
        _IC_CACHE[key] = made
    shutil.copytree(_IC_CACHE[key], out)
    text = (out / "scene.nml").read_text()
    for setting in extra:
        assert setting.startswith("output.")
        k, v = setting[len("output."):].split("=")
        line = next(l for l in text.splitlines() if l.strip().startswith(k + " ="))
        text = text.replace(line, f"    {k} = {v}")
    (out / "scene.nml").write_text(text)
    return out


def command(out: Path, ranks: int, *args: str) -> list[str]:
    cmd = [exe(), str(out / "scene.nml"), "--out", str(out), *args]
    return cmd if ranks == 1 else ["mpirun", "-np", str(ranks), *cmd]


def run(out: Path, ranks: int = 1, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    full = clean_mpi_env()
    full.update(env or {})
    return subprocess.run(command(out, ranks, *args), capture_output=True, text=True, timeout=300, env=full)


def arrays(path: Path) -> dict[str, np.ndarray]:
    """Every particle dataset of a snapshot."""
    found: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as f:
        for group in ("PartType0", "PartType1"):
            if group in f:
                for name, dset in f[group].items():
                    found[f"{group}/{name}"] = dset[()]
        found["Header/Time"] = np.asarray(f["Header"].attrs["Time"])
        found["Header/StepCount"] = np.asarray(f["Header"].attrs["StepCount"])
    return found


def assert_identical(a: Path, b: Path) -> None:
    x, y = arrays(a), arrays(b)
    assert set(x) == set(y)
    for name in x:
        assert np.array_equal(x[name], y[name]), name


def max_relative(a: Path, b: Path) -> float:
    x, y = arrays(a), arrays(b)
    worst = 0.0
    for name in x:
        if x[name].dtype.kind == "f":
            scale = max(np.abs(x[name]).max(), 1e-300)
            worst = max(worst, float(np.abs(x[name] - y[name]).max() / scale))
        else:
            assert np.array_equal(x[name], y[name]), name
    return worst


_RUN_CACHE: dict[tuple[str, ...], Path] = {}


def continuous(tmp_path: Path, scene: tuple[str, list[str]], ranks: int = 1) -> Path:
    """The run that was not interrupted (made once per scene and rank count)."""
    key = (scene[0], *scene[1], str(ranks))
    if key not in _RUN_CACHE or not _RUN_CACHE[key].exists():
        out = make_ic(tmp_path / f"continuous{ranks}", scene)
        proc = run(out, ranks)
        assert proc.returncode == 0, proc.stderr + proc.stdout
        _RUN_CACHE[key] = out
    return _RUN_CACHE[key]


def killed_and_restarted(out: Path, ranks: int, seed: int, hook: int = 3, max_attempts: int = 6) -> list[str]:
    """Run to the end, killed with SIGKILL in the middle of a checkpoint write (the first
    attempt, at its `hook`-th checkpoint, by the test hook) and then at random moments
    (a random 0-60 ms after the attempt wrote a new checkpoint, so that every attempt makes
    progress whatever the machine's speed), restarting each time from the newest good
    checkpoint; the last attempt runs to the end.  Returns what happened to each attempt."""
    rng = random.Random(seed)
    history = []
    newest = out / "snap_checkpoint.h5"
    for attempt in range(max_attempts):
        args = ["--restart"] if any(out.glob("snap_checkpoint*.h5")) else ["--force"]
        if newest.exists():
            with h5py.File(newest, "r") as f:
                history.append(f"from step {f['Checkpoint'].attrs['Step']}")
        env = clean_mpi_env()
        if attempt == 0:
            env["ASPH_TEST_KILL_IN_CHECKPOINT"] = str(hook)
        stamp = newest.stat().st_mtime_ns if newest.exists() else 0
        proc = subprocess.Popen(command(out, ranks, *args), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, env=env, start_new_session=True)
        kill_at = None
        while proc.poll() is None and 0 < attempt < max_attempts - 1:
            time.sleep(0.002)
            if kill_at is None and newest.exists() and newest.stat().st_mtime_ns != stamp:
                kill_at = time.monotonic() + rng.uniform(0.0, 0.06)
            if kill_at is not None and time.monotonic() >= kill_at:
                os.killpg(proc.pid, signal.SIGKILL)      # the whole job (mpirun and its ranks)
                break
        stdout, stderr = proc.communicate(timeout=300)
        if proc.returncode == 0:
            history.append("completed")
            return history
        assert proc.returncode in (-signal.SIGKILL, 137) or attempt == 0, stderr + stdout
        history.append("killed in a checkpoint write" if attempt == 0 else "killed")
    raise AssertionError(f"never completed: {history}")


@pytest.mark.parametrize("scene", [PANCAKE1D, PANCAKE2D, pytest.param(HDM2D, marks=pytest.mark.slow)],
                         ids=["pancake1d", "pancake2d", "hdm2d_small"])
def test_killed_runs_continue_bit_for_bit(tmp_path: Path, scene: tuple[str, list[str]]) -> None:
    reference = continuous(tmp_path, scene)
    out = make_ic(tmp_path / "killed", scene, "output.checkpoint_steps=20")
    history = killed_and_restarted(out, 1, seed=16)
    print(history)
    assert history[0] == "killed in a checkpoint write"
    for name in sorted(p.name for p in reference.glob("snap_0*.h5")):
        assert_identical(reference / name, out / name)


def test_sigterm_checkpoints_and_exits_75(tmp_path: Path) -> None:
    reference = continuous(tmp_path, PANCAKE1D)
    out = make_ic(tmp_path / "stopped", PANCAKE1D)       # no checkpoint cadence: the signal's only
    proc = run(out, 1, env={"ASPH_TEST_SIGNAL_AT_STEP": "500"})
    assert proc.returncode == STOPPED, proc.stderr + proc.stdout
    assert "stopped by signal 15 at step 500" in proc.stdout
    with h5py.File(out / "snap_checkpoint.h5", "r") as f:
        assert f["Checkpoint"].attrs["Step"] == 500
        assert f["Header"].attrs["StepCount"] == 500     # the checkpoint is a snapshot too
        assert "PartType0/Coordinates" in f
    proc = run(out, 1, "--restart")
    assert proc.returncode == 0, proc.stderr
    assert "restart from" in proc.stdout and "next snapshot 002" in proc.stdout
    for k in range(3):
        assert_identical(reference / f"snap_{k:03d}.h5", out / f"snap_{k:03d}.h5")


def test_corrupt_checkpoint_refused_or_fallen_back(tmp_path: Path) -> None:
    reference = continuous(tmp_path, PANCAKE1D)
    out = make_ic(tmp_path / "corrupt", PANCAKE1D, "output.checkpoint_steps=100")
    proc = run(out, 1, env={"ASPH_TEST_SIGNAL_AT_STEP": "450"})
    assert proc.returncode == STOPPED, proc.stderr
    newest = out / "snap_checkpoint.h5"
    with h5py.File(newest, "r") as f:                  # flip one bit of the stored positions
        offset = f["Checkpoint/Rank_0000/gas/x"].id.get_offset()
    raw = bytearray(newest.read_bytes())
    raw[offset + 8 * 10] ^= 0x01
    newest.write_bytes(bytes(raw))
    proc = run(out, 1, "--restart")
    assert proc.returncode == 6, proc.stderr
    assert "is corrupt: its checksum does not match" in proc.stderr and "--restart-fallback" in proc.stderr
    proc = run(out, 1, "--restart-fallback")
    assert proc.returncode == 0, proc.stderr
    assert "snap_checkpoint_prev.h5" in proc.stdout            # step 400
    assert_identical(reference / "snap_002.h5", out / "snap_002.h5")
    # a truncated file is refused as well
    stopped = make_ic(tmp_path / "truncated", PANCAKE1D)
    assert run(stopped, 1, env={"ASPH_TEST_SIGNAL_AT_STEP": "100"}).returncode == STOPPED
    path = stopped / "snap_checkpoint.h5"
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    proc = run(stopped, 1, "--restart")
    assert proc.returncode == 6 and "truncated or corrupt" in proc.stderr, proc.stderr


def test_changed_scene_refused_unless_safe(tmp_path: Path) -> None:
    out = make_ic(tmp_path / "changed", PANCAKE1D)
    assert run(out, 1, env={"ASPH_TEST_SIGNAL_AT_STEP": "50"}).returncode == STOPPED
    scene = out / "scene.nml"
    original = scene.read_text()
    scene.write_text(original.replace("h_factor = 1.2", "h_factor = 1.3").replace("alpha = 1\n", "alpha = 2\n"))
    proc = run(out, 1, "--restart")
    assert proc.returncode == 2, proc.stderr
    assert "smoothing.h_factor" in proc.stderr and "viscosity.alpha" in proc.stderr
    # t_end and outputs may change: the run ends at the new last output instead
    scene.write_text(original.replace("t_end = 0.21428571428571427", "t_end = 0.14285714285714285")
                     .replace("0.14285714285714285, 0.21428571428571427", "0.14285714285714285"))
    proc = run(out, 1, "--restart")
    assert proc.returncode == 0, proc.stderr
    assert (out / "snap_001.h5").exists() and not (out / "snap_002.h5").exists()


def test_no_checkpoint_is_an_input_error(tmp_path: Path) -> None:
    out = make_ic(tmp_path / "none", PANCAKE1D)
    proc = run(out, 1, "--restart")
    assert proc.returncode == 2 and "no checkpoint in" in proc.stderr, proc.stderr


@pytest.mark.slow
def test_restarts_under_mpirun(tmp_path: Path) -> None:
    """Two ranks: killed and restarted on two ranks is bit-identical to the continuous
    two-rank run; a two-rank checkpoint continued on one rank (and a one-rank checkpoint on
    two) agrees with the continuous run to round-off."""
    if shutil.which("mpirun") is None:
        pytest.skip("mpirun is not installed")
    scene = (PANCAKE1D[0], PANCAKE1D[1] + ["--set", "time.t_end=0.14285714285714285",
                                          "--set", "time.outputs=0.07142857142857142, 0.14285714285714285"])
    ref2 = continuous(tmp_path, scene, ranks=2)
    ref1 = continuous(tmp_path, scene, ranks=1)
    out = make_ic(tmp_path / "killed2", scene, "output.checkpoint_steps=20")
    killed_and_restarted(out, 2, seed=2, max_attempts=6)
    assert_identical(ref2 / "snap_001.h5", out / "snap_001.h5")
    # 2 -> 1 and 1 -> 2 ranks
    across = make_ic(tmp_path / "across", scene)
    assert run(across, 2, env={"ASPH_TEST_SIGNAL_AT_STEP": "80"}).returncode == STOPPED
    assert run(across, 1, "--restart").returncode == 0
    worst_21 = max_relative(ref1 / "snap_001.h5", across / "snap_001.h5")
    back = make_ic(tmp_path / "back", scene)
    assert run(back, 1, env={"ASPH_TEST_SIGNAL_AT_STEP": "80"}).returncode == STOPPED
    assert run(back, 2, "--restart").returncode == 0
    worst_12 = max_relative(ref2 / "snap_001.h5", back / "snap_001.h5")
    # the continuous runs on 1 and 2 ranks differ by the order of the halo's pair sums;
    # a restart on another rank count is one more such reordering: the same size
    worst_runs = max_relative(ref1 / "snap_001.h5", ref2 / "snap_001.h5")
    print(f"2->1 {worst_21:.2e}, 1->2 {worst_12:.2e}, continuous 1 vs 2 {worst_runs:.2e}")
    assert worst_21 < 1e-9 and worst_12 < 1e-9, (worst_21, worst_12, worst_runs)


@pytest.mark.slow
def test_python_driver_restarts_bit_for_bit(tmp_path: Path) -> None:
    """`asph run --restart` writes and reads the same checkpoint as asphpm: a run stopped by
    SIGTERM continues bit for bit under either driver."""
    name, settings = PANCAKE1D
    scene = str(RUNS / f"{name}.nml")
    reference = tmp_path / "py-continuous"
    proc = asph_cli("run", scene, "--out", str(reference), *settings, "--no-figure", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    stopped = tmp_path / "py-stopped"
    env = clean_mpi_env()
    env["ASPH_TEST_SIGNAL_AT_STEP"] = "300"
    proc = subprocess.run([*asph_command(), "run", scene, "--out", str(stopped), *settings,
                           "--set", "output.checkpoint_steps=100", "--no-figure", "--no-progress"],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == STOPPED, proc.stderr + proc.stdout
    with h5py.File(stopped / "snap_checkpoint.h5", "r") as f:
        step = int(f["Checkpoint"].attrs["Step"])
    assert 300 <= step < 320                           # the hook fires after the chunk reaching 300
    both = tmp_path / "pm-from-py"
    shutil.copytree(stopped, both)
    proc = asph_cli("run", scene, *settings, "--set", "output.checkpoint_steps=100", "--no-figure", "--no-progress",
                    "--restart", str(stopped))
    assert proc.returncode == 0, proc.stderr
    assert f"restart from '{stopped / 'snap_checkpoint.h5'}' (step {step}" in proc.stdout
    assert_identical(reference / "snap_002.h5", stopped / "snap_002.h5")
    proc = run(both, 1, "--restart")                   # the standalone program continues it too
    assert proc.returncode == 0, proc.stderr
    assert_identical(reference / "snap_002.h5", both / "snap_002.h5")
    # and refuses a changed scene, naming the key
    proc = asph_cli("run", scene, *settings, "--set", "smoothing.h_factor=1.3", "--no-figure", "--no-progress",
                    "--restart", str(both))
    assert proc.returncode == 2 and "smoothing.h_factor" in proc.stderr, proc.stderr


def asph_command() -> list[str]:
    return [sys.executable, "-m", "asph"]


def test_kill_during_a_snapshot_write_leaves_no_half_snapshot(tmp_path: Path) -> None:
    reference = continuous(tmp_path, PANCAKE1D)
    out = make_ic(tmp_path / "snapkill", PANCAKE1D, "output.checkpoint_steps=50")
    proc = run(out, 1, env={"ASPH_TEST_KILL_IN_SNAPSHOT": "2"})     # inside the write of snap_001
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert (out / "snap_000.h5").exists() and not (out / "snap_001.h5").exists()
    assert (out / "snap_001.h5.tmp").exists()                       # the half-written temporary
    proc = run(out, 1, "--restart")
    assert proc.returncode == 0, proc.stderr
    for k in range(3):
        assert_identical(reference / f"snap_{k:03d}.h5", out / f"snap_{k:03d}.h5")
