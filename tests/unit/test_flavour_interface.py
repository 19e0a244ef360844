"""The integrator is the loop: it says which steps run, never how a hydro flavour, the PM
solver or MPI does them (docs/DESIGN.md, "Hydro flavours").

Read from the Fortran sources: what SPH and ASPH do differently is asph_flavour's, which
selects on physics_t%hydro_kind; gravity is asked of asph_gravity; reductions are
asph_domain's; the scene reader takes &pm from asph_pm_options, not from the FFT solver.
"""
from __future__ import annotations

import re
from pathlib import Path

from conftest import ROOT

FORTRAN = ROOT / "src" / "fortran"


def source(module: str) -> str:
    """The text of a module's file (wherever it sits under src/fortran), comments removed."""
    found = [p for p in FORTRAN.rglob(f"{module}.f90")]
    assert len(found) == 1, f"{module}.f90: {found}"
    return "\n".join(line.split("!", 1)[0] for line in found[0].read_text().splitlines())


def used_modules(text: str) -> set[str]:
    return {m.lower() for m in re.findall(r"^\s*use\s*(?:,\s*\w+\s*::)?\s*(\w+)", text, re.M | re.I)}


def test_the_integrator_never_asks_which_flavour_runs() -> None:
    text = source("asph_integrator")
    # neither the flavours' own modules nor a branch on the flavour
    assert not {"asph_htensor", "asph_smoothing"} & used_modules(text)
    branches = [line.strip() for line in text.splitlines()
                if re.search(r"\b(if|case)\b", line, re.I)
                and re.search(r"anisotropic|hydro_kind|HYDRO_(SPH|ASPH)|\baniso\b", line, re.I)]
    assert not branches, branches
    # nor the ASPH shape fields (h_lo, h_hi, gmap) it used to pick by hand
    assert not re.search(r"%(h_lo|h_hi|gmap)\b", text), "the integrator reads a flavour's fields"


def flavour_text() -> str:
    """asph_flavour and its pair interactions (asph_flavour_pairs.inc, included by asph_hydro)."""
    inc = [p for p in FORTRAN.rglob("asph_flavour_pairs.inc")]
    assert len(inc) == 1, inc
    pairs = "\n".join(line.split("!", 1)[0] for line in inc[0].read_text().splitlines())
    return source("asph_flavour") + "\n" + pairs


def test_the_pair_loops_take_their_geometry_from_the_flavour() -> None:
    text = source("asph_hydro")
    assert "asph_flavour" in used_modules(text)
    assert re.search(r"^\s*include\s+'asph_flavour_pairs\.inc'", text, re.M)
    for name in ("flavour_pair_w", "flavour_pair_gradient", "flavour_pair_mu", "flavour_kernel_constants"):
        assert re.search(rf"\b{name}\s*\(", text), name
    assert not re.search(r"\baniso\b", text, re.I)


def test_every_flavour_procedure_selects_each_kind() -> None:
    # each procedure that branches names ASPH and falls back to SPH (case default), so a new
    # HYDRO_ value must be added case by case (DESIGN.md's list of what a flavour provides)
    text = flavour_text()
    bodies = re.findall(r"^\s*(?:pure\s+|logical\s+|real\(dp\)\s+)*(?:subroutine|function)\s+(\w+)(.*?)"
                        r"^\s*end\s+(?:subroutine|function)", text, re.M | re.S | re.I)
    names = {name for name, _ in bodies}
    assert {"flavour_update_smoothing", "flavour_predict_smoothing", "flavour_timestep", "flavour_pair_gradient",
            "flavour_pair_mu", "flavour_check_limits"} <= names
    for name, body in bodies:
        if "select case" in body.lower():
            assert "case (hydro_asph)" in body.lower() and "case default" in body.lower(), name


def test_the_integrator_calls_no_mpi_and_reads_no_pm_internals() -> None:
    text = source("asph_integrator")
    assert "mpi_f08" not in used_modules(text)
    assert not re.search(r"\bcall\s+MPI_", text, re.I)
    assert not re.search(r"%grav%pm\b", text), "the integrator reads the PM's fields"
    assert "asph_pm" not in used_modules(text)


def test_the_scene_reader_does_not_sit_above_the_fft_solver() -> None:
    uses = used_modules(source("asph_scene"))
    assert "asph_pm_options" in uses
    assert not {"asph_pm", "asph_pm_mesh"} & uses
    assert not {"asph_pm", "asph_pm_mesh"} & used_modules(source("asph_pm_options"))
