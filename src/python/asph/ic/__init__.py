"""Initial conditions: each generator turns a scene into particle arrays.

``make_particles(scene)`` dispatches on ``&scene ic`` and returns the gas (when the scene
has hydro) and the dark matter (when it has ``dark_matter``); ``make(scene)`` is the gas
alone.
"""
from __future__ import annotations

from ..scene import Scene
from .particles import DMParticles, GasParticles, InitialParticles


def make_particles(scene: Scene) -> InitialParticles:
    """The initial particles of a scene."""
    ic = scene["scene"]["ic"]
    if ic == "shocktube":
        from .shocktube import shock_tube
        return InitialParticles(gas=shock_tube(scene))
    if ic == "sedov":
        from .sedov import sedov
        return InitialParticles(gas=sedov(scene))
    if ic in ("zeldovich", "linear_mode"):
        from .cosmological import plane_wave
        return plane_wave(scene)
    if ic == "file":
        from .file import read_ic_file
        return read_ic_file(scene)
    if ic == "noh":
        from .noh import noh
        return InitialParticles(gas=noh(scene))
    if ic == "gaussian_field":
        from .gaussian_field import gaussian_field
        return gaussian_field(scene)
    raise AssertionError(f"scene.py admitted an unknown ic '{ic}'")


def make(scene: Scene) -> GasParticles:
    """The initial gas particles of a scene."""
    gas = make_particles(scene).gas
    if gas is None:
        raise AssertionError("the scene has no gas")
    return gas


__all__ = ["DMParticles", "GasParticles", "InitialParticles", "make", "make_particles"]
