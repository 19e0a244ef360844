"""The 1D pancake reference where it is needed: Paper I's pancake recognised in a scene, its
profile at a/a_c read from the package's stored files or computed with
asph.reference.pancake1d (independent of the engine) and cached.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..scene import Scene

#: Paper I's 1D pancake (PHYSICS.md §5.1), which the reference solver integrates.
PAPER_PANCAKE = {"omega_b": 0.5, "omega_dm": 0.5, "a_c": 1.0 / 7.0, "a_start": 1.0 / 28.0, "u_start": 1e-8}


def is_paper_pancake(scene: Scene) -> bool:
    """Does the scene set up the pancake the reference solver computes?"""
    if scene.ndim != 1 or scene["scene"]["ic"] != "zeldovich" or scene["physics"]["hydro"] == "none":
        return False
    z, c = scene["zeldovich"], scene["cosmology"]
    got = {"omega_b": c["omega_b"], "omega_dm": c["omega_dm"], "a_c": z["a_c"],
           "a_start": scene["time"]["a_start"], "u_start": z["u_start"]}
    return all(abs(got[k] - v) <= 1e-9 * abs(v) for k, v in PAPER_PANCAKE.items()) and \
        list(z["wavevector"][:1]) == [1.0] and scene["box"]["size"][0] == 1.0


def pancake_reference(a_over_ac: float, cache_dir: Path, n_gas: int = 1000) -> Any:
    """The reference profile at a/a_c, from the cache or computed (~20 s at 1000 zones)."""
    from .pancake1d import Profile, solve
    path = cache_dir / f"reference_a{a_over_ac:.4g}_n{n_gas}.npz"
    if path.is_file():
        return Profile.load(path)
    profile = solve([a_over_ac], n_gas=n_gas)[a_over_ac]
    cache_dir.mkdir(parents=True, exist_ok=True)
    profile.save(path)
    return profile


def reference_profile(a_over_ac: float, directory: str | Path | None = None,
                      compute_zones: int = 1000) -> Any:
    """The 1D reference Profile at a/a_c: the stored file (a/a_c = 0.5, 1, 1.5, 3; 4000
    zones) from `directory`, $ASPH_REFERENCE_DIR or the package's data (asph.resources);
    for other times computed at `compute_zones` zones and cached in the current directory's
    out/reference/."""
    from ..resources import reference_file
    from .pancake1d import FILE_PATTERN, Profile
    name = FILE_PATTERN.format(a_over_ac)
    for base in (directory, os.environ.get("ASPH_REFERENCE_DIR")):
        if base is not None and (Path(base) / name).is_file():
            return Profile.load(Path(base) / name)
    stored = reference_file(name)
    if stored is not None:
        return Profile.load(stored)
    return pancake_reference(a_over_ac, Path("out") / "reference", compute_zones)
