"""The Fortran layers: src/fortran/<layer>/ holds the modules of one layer, and a module may
`use` only modules of its own layer or of a lower one (never a peer on the same level).

LAYERS below is the one definition of the order (docs/DESIGN.md, "Fortran layers", lists the
same folders with their modules; a test checks that the two agree). A new file goes into
the folder of the lowest layer whose modules it needs; if that puts it beside nothing that
fits, the table is where a new layer or a new rule is written down.
"""
from __future__ import annotations

import re
from pathlib import Path

from conftest import ROOT

FORTRAN = ROOT / "src" / "fortran"

# Bottom to top. Folders on one level are peers: neither may use the other (hydro and
# gravity are independent physics; io links HDF5 and the f2py layer must not).
LAYERS: list[tuple[str, ...]] = [
    ("base",),               # kinds, errors, text, timers, sort, matrix: no physics
    ("model",),              # what is simulated: box, particles, physics choices, cosmology
    ("parallel",),           # MPI: domain (communicator, slabs, reductions), exchange
    ("hydro", "gravity"),    # the two physics: SPH/ASPH; PM and sheets
    ("run",),                # scene, state, clock, time bins, checks, integrator
    ("io", "api"),           # HDF5 snapshots for asphpm; the f2py layer and its sessions
    ("app",),                # the standalone program asphpm
]
LEVEL = {folder: level for level, folders in enumerate(LAYERS) for folder in folders}

MODULE = re.compile(r"^\s*module\s+(?!procedure\b)(\w+)\s*(?:!.*)?$", re.I | re.M)
PROGRAM = re.compile(r"^\s*program\s+(\w+)", re.I | re.M)
# `use m`, `use :: m`, `use, non_intrinsic :: m`; `use, intrinsic :: m` is the compiler's
USE = re.compile(r"^\s*use\s*(?:,\s*non_intrinsic\s*)?(?:::)?\s*(\w+)", re.I | re.M)


def sources() -> list[Path]:
    return sorted(p for p in FORTRAN.rglob("*") if p.suffix in {".f90", ".in"} and p.is_file())


def strip_comments(text: str) -> str:
    return "\n".join(line.split("!", 1)[0] for line in text.splitlines())


def units(path: Path) -> list[str]:
    text = strip_comments(path.read_text())
    return [m.lower() for m in MODULE.findall(text)] + [p.lower() for p in PROGRAM.findall(text)]


def used(path: Path) -> set[str]:
    text = strip_comments(path.read_text())
    return {m.lower() for m in USE.findall(text)}


def folder(path: Path) -> str:
    return path.relative_to(FORTRAN).parts[0]


def module_folders() -> dict[str, str]:
    return {unit: folder(p) for p in sources() for unit in units(p)}


def violations(owners: dict[str, str], uses: dict[str, tuple[str, set[str]]]) -> list[str]:
    """'file: module (layer) uses module (layer)' for every use that is not downward."""
    bad = []
    for name, (where, modules) in sorted(uses.items()):
        for module in sorted(modules):
            if module not in owners:
                continue                      # a library's module (mpi_f08, hdf5, ...)
            lo, hi = owners[module], where
            if lo != hi and LEVEL[lo] >= LEVEL[hi]:
                bad.append(f"{name} ({hi}) uses {module} ({lo})")
    return bad


def test_every_source_sits_in_a_layer_folder() -> None:
    files = sources()
    assert len(files) > 30
    loose = [p.name for p in files if len(p.relative_to(FORTRAN).parts) != 2 or folder(p) not in LEVEL]
    assert not loose, (f"Fortran sources outside the layer folders {sorted(LEVEL)}: {loose} "
                       "(place them by tests/unit/test_layers.py's LAYERS and add them to that "
                       "folder's meson.build)")


def test_one_module_per_file_named_after_it() -> None:
    for path in sources():
        found = units(path)
        assert len(found) == 1, f"{path.relative_to(ROOT)} holds {found or 'no unit'}"
        stem = path.name.removesuffix(".in").removesuffix(".f90")
        assert found[0] == stem.lower(), f"{path.relative_to(ROOT)} holds {found[0]}"


def test_every_source_is_built_by_its_folders_meson_build() -> None:
    for path in sources():
        build = path.parent / "meson.build"
        assert build.is_file(), f"{path.parent.relative_to(ROOT)} has no meson.build"
        assert f"'{path.name}'" in build.read_text(), f"{build.relative_to(ROOT)} does not build {path.name}"
    top = (FORTRAN / "meson.build").read_text()
    for name in LEVEL:
        assert f"subdir('{name}')" in top, f"src/fortran/meson.build does not enter {name}/"


def test_no_layer_uses_a_higher_or_peer_layer() -> None:
    owners = module_folders()
    assert {"asph_kinds", "asph_hydro", "asph_pm", "asph_integrator", "asph_api"} <= set(owners)
    uses = {units(p)[0]: (folder(p), used(p)) for p in sources()}
    assert sum(len(m) for _, m in uses.values()) > 150          # the parse finds the uses
    bad = violations(owners, uses)
    assert not bad, "layer order broken (tests/unit/test_layers.py LAYERS):\n" + "\n".join(bad)


def test_the_check_would_see_an_upward_or_sideways_use() -> None:
    owners = {"asph_kinds": "base", "asph_hydro": "hydro", "asph_pm": "gravity", "asph_state": "run"}
    uses = {"asph_kinds": ("base", {"asph_state"}),          # upward
            "asph_hydro": ("hydro", {"asph_pm", "asph_kinds", "mpi_f08"}),   # sideways + fine
            "asph_state": ("run", {"asph_hydro", "asph_pm"})}                 # fine
    assert violations(owners, uses) == ["asph_hydro (hydro) uses asph_pm (gravity)",
                                        "asph_kinds (base) uses asph_state (run)"]


def test_the_parse_sees_every_form_of_use(tmp_path: Path) -> None:
    src = tmp_path / "x.f90"
    src.write_text("module x_mod  ! one\n  use a_mod, only: f\n  USE :: b_mod\n"
                   "  use, intrinsic :: iso_c_binding\n  use, non_intrinsic :: c_mod\n"
                   "  ! use d_mod\n  interface\n  module procedure g\n  end interface\nend module x_mod\n")
    assert units(src) == ["x_mod"]
    assert used(src) == {"a_mod", "b_mod", "c_mod"}


def test_the_design_page_lists_the_same_layers() -> None:
    text = (ROOT / "docs" / "DESIGN.md").read_text()
    section = text.split("## Fortran layers", 1)[1].split("\n## ", 1)[0]
    # | level | folder(s) | modules |
    rows = re.findall(r"^\|\s*(\d+)\s*\|([^|]+)\|([^|]+)\|", section, flags=re.M)
    table = {f.strip(" `/"): (int(level), modules) for level, folders, modules in rows
             for f in folders.split(",")}
    assert {f: level for f, (level, _) in table.items()} == LEVEL, \
        "docs/DESIGN.md's layer table differs from LAYERS"
    for module, where in module_folders().items():
        assert f"`{module}`" in table[where][1], f"docs/DESIGN.md does not list {module} under {where}/"
