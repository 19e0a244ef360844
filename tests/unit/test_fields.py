"""The engine's per-particle field table (asph_particles.f90) against what uses it.

* Python's snapshot tables (asph.snapshot.GAS_FIELDS, DM_FIELDS) list the same datasets with
  the same shapes, units, scale-factor exponents, descriptions and aliases as the Fortran
  table that both writers loop over.
* For every scene in runs/ (shrunk to a few hundred particles, a few steps) the fields the
  engine holds are exactly those whose predicate holds, and those predicates say what the
  scene's physics says (read here from the scene's own strings, not from the engine): no
  tensor without ASPH, no switch state without shock tracking, no viscous mu without a
  viscosity, no div v for ASPH without time bins, no gravity field without gravity, no
  bins without timestep = 'bins', no dark-matter fields without dark matter.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from asph.driver import Run
from asph.scene import Scene
from asph.snapshot import DM_FIELDS, GAS_FIELDS

from conftest import RUNS

#: Python's dataset kinds for the engine's (components, type): 1 real, 2 integer, 3 integer(8)
KINDS = {(1, 1): "scalar", (2, 1): "vector", (3, 1): "tensor", (1, 3): "ids", (1, 2): "bins"}

#: Each scene of runs/ shrunk (particles, mesh, output) so that it starts and steps in < 1 s.
SMALL = {
    "gaussian_field": ["gaussian_field.n_side=64", "gaussian_field.n_max=16", "pm.n_mesh=64"],
    "linear_mode": ["linear_mode.n_side=16", "pm.n_mesh=32"],
    "noh": ["noh.n_side=40"],
    "sedov": ["sedov.n_side=12"],
}
SCENES = sorted(p.stem for p in RUNS.glob("*.nml"))
#: and the options that add fields, which no scene of runs/ sets
VARIANTS = {
    "sod1d_inviscid": ("sod1d", ["physics.viscosity='none'"]),
    "sod1d_balsara_bins": ("sod1d", ["viscosity.balsara=.true.", "time.timestep='bins'"]),
    "sod1d_asph_ideal_h": ("sod1d_asph", ["asph.ideal_h_weight=0.5"]),
}


def _small(scene: Scene) -> list[str]:
    ic = scene["scene"]["ic"]
    if ic == "zeldovich":
        out = [f"zeldovich.n_side={32 if scene.ndim == 1 else 12}"]
        return out + (["pm.n_mesh=32"] if scene["physics"]["gravity"] == "pm" else [])
    if ic == "shocktube":
        keys = scene["shocktube"]
        if "n_lattice" in keys and keys["n_lattice"]:
            return ["shocktube.n_lattice=32"]
        return [f"shocktube.n_left={ {1: 200, 2: 24, 3: 16}[scene.ndim] }"]
    if ic == "sedov" and scene.ndim == 3:
        return ["sedov.n_side=12"]
    return SMALL.get(ic, [])


def _run(name: str, extra: list[str]) -> tuple[Scene, Run]:
    scene = Scene.read(RUNS / f"{name}.nml", extra)
    scene = Scene.read(RUNS / f"{name}.nml", _small(scene) + extra)
    run = Run(scene)
    next(run.sim.steps_to(scene["time"]["t_end"], chunk=2))    # the first block of the bins is open
    return scene, run


def test_python_tables_are_the_engine_table() -> None:
    scene, run = _run("sod1d", [])
    fields = run.sim.fields()
    run.close()
    for part, table in (("gas", GAS_FIELDS), ("dm", DM_FIELDS)):
        rows = {f.dataset: f for f in fields if f.part == part and f.dataset}
        stored = {k for k, spec in table.items() if not spec.derived}
        assert set(rows) == stored, part
        for name, f in rows.items():
            spec = table[name]
            assert KINDS[(f.comps, f.kind)] == spec.kind, name
            assert f.dims == spec.dims, name
            if spec.a_exp is None:        # -3 gamma: the pressure
                assert (f.a_exp, f.a_exp_gamma) == (0.0, -3.0), name
            else:
                assert (f.a_exp, f.a_exp_gamma) == (spec.a_exp, 0.0), name
            assert f.description == spec.description, name
            assert f.alias == spec.alias, name
    # every field is run state a checkpoint keeps (asph_particles says why)
    assert all(f.run_state for f in fields)


def _expected(scene: Scene) -> dict[tuple[str, str], bool]:
    """What the scene's physics calls for, from its strings (independent of the engine)."""
    ph, vi = scene["physics"], scene["viscosity"]
    gas = ph["hydro"] != "none"
    asph = ph["hydro"] == "asph"
    bins = scene["time"]["timestep"] == "bins"
    switch = ph["viscosity"] == "shock_tracking"
    viscous = ph["viscosity"] != "none"
    return {("gas", "x"): gas, ("gas", "metric"): gas and asph, ("gas", "h_lo"): gas and asph,
            ("gas", "visc_on"): gas and switch, ("gas", "visc_hold"): gas and switch,
            ("gas", "mu_max"): gas and viscous,
            ("gas", "divv"): gas and (not asph or bins),
            ("gas", "sigma"): gas and (asph or switch or (vi["balsara"] and viscous)),
            ("gas", "psi"): gas and asph and scene["asph"]["ideal_h_weight"] > 0,
            ("gas", "gacc"): gas and ph["gravity"] != "none",
            ("gas", "tbin"): gas and bins, ("gas", "ti_end"): gas and bins,
            ("dm", "x"): ph["dark_matter"], ("dm", "tbin"): ph["dark_matter"] and bins}


@pytest.mark.parametrize("case", SCENES + sorted(VARIANTS))
def test_allocated_fields_are_the_physics(case: str) -> None:
    name, extra = VARIANTS.get(case, (case, []))
    scene, run = _run(name, extra)
    fields = run.sim.fields()
    run.close()
    held = {(f.part, f.name) for f in fields if f.allocated}
    assert held == {(f.part, f.name) for f in fields if f.needed}
    for key, want in _expected(scene).items():
        assert (key in held) == want, key
