"""Initial conditions: each generator turns a scene into particle arrays.

``make(scene)`` dispatches on ``&scene ic``.  Every generator returns a
:class:`~asph.ic.particles.GasParticles` (and, with dark matter, DM particles).
"""
from __future__ import annotations

from ..scene import Scene
from .particles import GasParticles


def make(scene: Scene) -> GasParticles:
    """The initial gas particles of a scene."""
    ic = scene["scene"]["ic"]
    if ic == "shocktube":
        from .shocktube import shock_tube
        return shock_tube(scene)
    raise AssertionError(f"scene.py admitted an unknown ic '{ic}'")


__all__ = ["GasParticles", "make"]
