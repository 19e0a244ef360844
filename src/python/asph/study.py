"""Scenes that run as a set: the `&study` group names methods and particle numbers, and
`asph run` runs every combination (each in its own output directory), then draws one
figure over all of them.  The same machinery is the start of `asph study` (accuracy
against wall time).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .scene import Scene

#: Each method as scene overrides (PHYSICS.md §5.4: Paper I's SPH is h ∝ rho^(-1/3) in 1D
#: with viscosity for every approaching pair; its ASPH has h_x ∝ 1/rho and shock tracking).
def method_overrides(method: str, ndim: int) -> list[str]:
    if method == "asph":
        return ["physics.hydro='asph'", "physics.viscosity='shock_tracking'", "smoothing.h_rule='density'"]
    if method == "sph":
        rule = "pseudo3d" if ndim == 1 else "density"
        return ["physics.hydro='sph'", "physics.viscosity='monaghan'", f"smoothing.h_rule='{rule}'"]
    raise ValueError(f"unknown method '{method}'")


#: The IC key that sets the particle number.
SIZE_KEYS = {"zeldovich": "zeldovich.n_side", "shocktube": "shocktube.n_left", "linear_mode": "linear_mode.n_side"}


@dataclass
class Member:
    """One run of a study: its label, scene and output directory."""

    label: str
    method: str
    size: int | None
    scene: Scene
    out: Path | None


def members(scene: Scene, out: Path | None) -> list[Member]:
    """The runs a scene asks for: one per (method, size) of `&study`, or the scene itself."""
    study = scene["study"]
    methods = study["methods"] or [None]
    sizes = study["sizes"] or [None]
    if methods == [None] and sizes == [None]:
        return [Member(label=scene.name, method="scene", size=None, scene=scene, out=out)]
    ic = scene["scene"]["ic"]
    runs = []
    for method in methods:
        for size in sizes:
            overrides = method_overrides(method, scene.ndim) if method else []
            if size is not None:
                if ic not in SIZE_KEYS:
                    raise ValueError(f"&study sizes: ic = '{ic}' has no particle-number key")
                overrides.append(f"{SIZE_KEYS[ic]}={size}")
            member = scene
            for item in overrides:
                member = member.with_override(item, check=False)
            member.check()   # once, after all overrides (they may only make sense together)
            label = "_".join(str(p) for p in (method or "scene", size) if p is not None)
            runs.append(Member(label=label, method=method or "scene", size=size, scene=member,
                               out=(out / label) if out is not None else None))
    return runs
