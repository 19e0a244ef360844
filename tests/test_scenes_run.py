"""Every scene in runs/ runs a few steps end to end (so no scene rots), through the
command line, writing its snapshots and figure."""
from __future__ import annotations

from pathlib import Path

import h5py
import pytest

from conftest import RUNS, asph_cli

SCENES = sorted(RUNS.glob("*.nml"))


@pytest.mark.parametrize("scene", SCENES, ids=[p.stem for p in SCENES])
def test_scene_runs_a_few_steps(scene: Path, tmp_path: Path) -> None:
    out = tmp_path / scene.stem
    proc = asph_cli("run", str(scene), "--out", str(out), "--no-progress",
                    "--set", "time.outputs=0.001", "--set", "time.t_end=0.001", "--set", "time.max_steps=50")
    assert proc.returncode == 0, proc.stderr
    assert (out / "scene.nml").is_file() and (out / "ic.h5").is_file()
    snaps = sorted(out.glob("snap_*.h5"))
    assert len(snaps) == 1
    with h5py.File(snaps[0]) as f:
        assert f["Header"].attrs["Time"] == pytest.approx(0.001)
        assert f["PartType0/Density"].shape[0] == f["Header"].attrs["NumPart_ThisFile"][0]
    assert list(out.glob("*.png")), "the scene's figure was not drawn"
