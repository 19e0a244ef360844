"""Every scene in runs/ runs a few steps end to end (so no scene rots), through the
command line, writing its snapshots and figure."""
from __future__ import annotations

from pathlib import Path

import h5py
import pytest

from asph.scene import Scene
from asph.snapshot import read_snapshot

from conftest import RUNS, asph_cli

SCENES = sorted(RUNS.glob("*.nml"))


@pytest.mark.parametrize("scene", SCENES, ids=[p.stem for p in SCENES])
def test_scene_runs_a_few_steps(scene: Path, tmp_path: Path) -> None:
    out = tmp_path / scene.stem
    t = 0.001
    if Scene.read(scene).comoving:  # expansion = 'eds': times are scale factors, from a_start on
        t = 1.01 * Scene.read(scene)["time"]["a_start"]
    proc = asph_cli("run", str(scene), "--out", str(out), "--no-progress",
                    "--set", f"time.outputs={t!r}", "--set", f"time.t_end={t!r}", "--set", "time.max_steps=50")
    assert proc.returncode == 0, proc.stderr
    runs = sorted(p.parent for p in out.rglob("scene.nml"))
    assert runs == [out], "the run did not write its resolved scene"
    for run in runs:
        assert (run / "ic.h5").is_file()
        snaps = sorted(run.glob("snap_*.h5"))
        assert len(snaps) == 1
        with h5py.File(snaps[0]) as f:
            assert read_snapshot(snaps[0]).time == pytest.approx(t)   # a with expansion (Header/Scale-factor)
            if "PartType0" in f:
                assert f["PartType0/Density"].shape[0] == f["Header"].attrs["NumPart_ThisFile"][0]
            else:  # dark matter only
                assert f["PartType1/Masses"].shape[0] == f["Header"].attrs["NumPart_ThisFile"][1] > 0
    assert list(out.glob("*.png")), "the scene's figure was not drawn"
