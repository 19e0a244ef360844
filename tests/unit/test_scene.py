"""Scenes: the schema, defaults shared with the Fortran reader, and bad input."""
from __future__ import annotations

from pathlib import Path

import f90nml
import numpy as np
import pytest

from asph import FortranError, InitialConditionError, SceneError
from asph.engine import Simulation
from asph.ic import make
from asph.scene import SCHEMA, Scene

from conftest import RUNS, asph_cli, scene_from


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scene.nml"
    path.write_text(text)
    return path


def test_python_defaults_equal_the_engine_defaults(tmp_path: Path) -> None:
    scene = scene_from("&scene name='defaults' /")
    sim = Simulation(scene)
    sim.write_resolved(tmp_path / "engine.nml")
    sim.close()
    engine = f90nml.read(str(tmp_path / "engine.nml"))
    for group, body in engine.items():
        for key, value in body.items():
            ours = scene[group][key]
            if isinstance(value, list):  # fixed-length arrays; the outputs sentinel is -1
                value = [v for v in value if not (group == "time" and key == "outputs" and v < 0)]
            if isinstance(ours, float) or (isinstance(ours, list) and ours and isinstance(ours[0], float)):
                assert np.allclose(value, ours, rtol=1e-15, atol=0), (group, key)
            elif isinstance(ours, str):
                assert str(value).strip() == ours, (group, key)
            else:
                assert value == ours, (group, key)
    engine_groups = {g for g, keys in SCHEMA.items() if any(k.engine for k in keys.values())} - {"output"}
    assert engine_groups <= set(engine)


def test_every_run_scene_is_valid() -> None:
    for path in sorted(RUNS.glob("*.nml")):
        Scene.read(path)


@pytest.mark.parametrize("text,needle", [
    ("&scene ndim = 1\n", "not a valid namelist"),                       # group never closed
    ("&scnee ndim = 1 /\n", "did you mean 'scene'"),
    ("&time t_edn = 0.1 /\n", "did you mean 't_end'"),
    ("&time t_end = 'soon' /\n", "expected a real number"),
    ("&scene ndim = 4 /\n", "ndim = 4 is not 1, 2 or 3"),
    ("&physics hydro = 'sfh' /\n", "did you mean 'sph'"),
    ("&box periodic = 3 /\n", "expected a logical"),
    ("&time t_end = 0.1, outputs = 0.2 /\n", "outputs must lie in [0, t_end]"),
    # with expansion the interval starts at a_start, and `asph check` refuses what the engine would
    ("&physics expansion='eds' / &time a_start=0.1, t_end=0.5, outputs=0.05 /\n",
     "outputs must lie in [a_start, t_end] = [0.1, 0.5]; got 0.05"),
    ("", "has no namelist group"),                                          # an empty file
    ("! only a comment\n", "has no namelist group"),
])
def test_bad_scenes_are_refused_with_a_clear_message(tmp_path: Path, text: str, needle: str) -> None:
    with pytest.raises(SceneError, match=None) as err:
        Scene.read(write(tmp_path, text))
    assert needle in str(err.value)


EDS = "&physics expansion='eds' / &time a_start=0.1, t_end=0.5 / "


@pytest.mark.parametrize("text,needle", [
    ("&physics gravity='pm' / &box periodic=.false. /", "needs a periodic box"),
    ("&scene ndim=2 / &physics gravity='pm' / &box size=1.0, 2.0 /", "needs a cubic box"),
    ("&physics expansion='eds' / &time t_end=0.5 /", "needs &time a_start"),
    ("&time a_start=0.1 /", "used only with expansion"),
    (EDS + "&box size=2.0 /", "&box size must be 1"),
    (EDS + "&hydro gamma=1.4 /", "needs &hydro gamma = 5/3"),
    (EDS + "&cosmology omega_b=0.5, omega_dm=0.6 /", "omega_b + omega_dm must be 1"),
    (EDS, "no dark matter needs &cosmology omega_dm = 0"),
    (EDS.replace("'eds'", "'eds', dark_matter=.true., hydro='none'") + "&cosmology omega_b=0.5, omega_dm=0.5 /",
     "hydro = 'none' (no gas) needs &cosmology omega_b = 0"),
])
def test_gravity_and_expansion_requirements_are_explained(text: str, needle: str) -> None:
    with pytest.raises(FortranError) as err:
        Simulation(scene_from(text))
    assert needle in str(err.value) and err.value.is_input_error


def test_engine_refuses_bad_values() -> None:
    with pytest.raises(FortranError, match="gamma must be > 1"):
        Simulation(scene_from("&hydro gamma = 0.9 /"))


def test_too_few_particles_for_the_kernel() -> None:
    from asph.driver import Run
    with pytest.raises(FortranError, match="too few particles for the kernel"):
        Run(scene_from("&scene ndim=1 / &box size=2.0 / &shocktube x0=1.0, n_left=8 /"))


@pytest.mark.parametrize("field,value,needle", [
    ("x", np.nan, "x is not finite"),
    ("u", np.nan, "u is not finite"),
    ("x", 2.5, "lies outside the box"),
    ("u", -1.0, "u = -1 is not positive"),
])
def test_bad_initial_conditions_are_named(field: str, value: float, needle: str) -> None:
    scene = Scene.read(RUNS / "sod1d.nml")
    gas = make(scene)
    getattr(gas, field)[17] = value
    with pytest.raises(InitialConditionError, match="particle 17") as err:
        gas.check(scene["box"]["size"], scene["box"]["periodic"])
    assert needle in str(err.value)
    # the engine's own check names the particle too (the standalone program relies on it)
    sim = Simulation(scene)
    sim.load_gas(gas)
    with pytest.raises(FortranError, match=r"gas particle 18 \(id 18\)") as err2:
        sim.start()
    assert err2.value.is_input_error
    sim.close()


def test_cli_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path: Path) -> None:
    scene = write(tmp_path, "&scene name='x' / &time t_edn = 0.1 /\n")
    out = tmp_path / "out"
    proc = asph_cli("run", str(scene), "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("asph: error:") and "t_end" in lines[0]
    assert not out.exists()


def test_cli_refuses_an_existing_output_directory(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "precious.h5"
    keep.write_text("do not touch")
    proc = asph_cli("ic", str(RUNS / "sod1d.nml"), "--out", str(out))
    assert proc.returncode == 2 and "--force" in proc.stderr
    assert keep.read_text() == "do not touch" and sorted(p.name for p in out.iterdir()) == ["precious.h5"]


def test_cli_too_few_particles_exits_2(tmp_path: Path) -> None:
    proc = asph_cli("ic", str(RUNS / "sod1d.nml"), "--out", str(tmp_path / "o"), "--set", "shocktube.n_left=8")
    assert proc.returncode == 2
    assert "too few particles for the kernel" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_help_of_every_subcommand() -> None:
    for sub in ("run", "ic", "check", "info", "bench"):
        proc = asph_cli(sub, "--help")
        assert proc.returncode == 0 and "usage: asph " + sub in proc.stdout


def test_overrides_are_checked_once_after_all_of_them(capsys: pytest.CaptureFixture[str]) -> None:
    # outputs = 0.04 is beyond the scene's own t_end only until the next override moves t_end:
    # each override checked alone refused the pair
    from asph.cli import main
    sod = str(RUNS / "sod1d.nml")
    assert main(["check", sod, "--set", "time.t_end=0.04", "--set", "time.outputs=0.04"]) == 0
    resolved = f90nml.reads(capsys.readouterr().out)
    assert resolved["time"]["t_end"] == 0.04 and resolved["time"]["outputs"] == 0.04
    assert main(["check", sod, "--set", "time.outputs=0.04", "--set", "time.t_end=0.03"]) == 2
    assert "outputs must lie in [0, t_end] = [0, 0.03]; got 0.04" in capsys.readouterr().err


def test_check_and_run_agree_on_outputs_before_a_start(capsys: pytest.CaptureFixture[str]) -> None:
    from asph.cli import main
    scene = str(RUNS / "pancake2d_tilted.nml")
    assert main(["check", scene, "--set", "time.outputs=0.01"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("asph: error: &time outputs must lie in [a_start, t_end]") and "got 0.01" in err


def test_a_file_that_is_not_a_namelist_is_one_clean_error(capsys: pytest.CaptureFixture[str]) -> None:
    from asph.cli import main
    assert main(["check", str(RUNS.parent / "README.md")]) == 2
    out, err = capsys.readouterr()
    assert out == ""                                  # f90nml's parser state is not printed
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "is not a valid namelist file (" in lines[0] and "&scene" in lines[0]
