"""Independent reference solutions ("truth") for the asph tests.

* :mod:`asph.reference.riemann` — exact Riemann solver for the ideal-gas Euler equations
  (Toro's exact solver; PHYSICS.md §8.3 shock tubes).
* :mod:`asph.reference.zeldovich` — exact Zel'dovich plane-wave pancake before shell crossing
  (PHYSICS.md §5.2, §5.5).
* :mod:`asph.reference.noh` — Noh's implosion, planar / cylindrical / spherical (stability suite).
* :mod:`asph.reference.eds` — Einstein–de Sitter superconformal time and leapfrog factors
  (PHYSICS.md §1.1, §1.4).

Pure Python/numpy; nothing here imports the compiled engine.
"""
from __future__ import annotations

from . import eds
from .riemann import RiemannSolution, sample, solve, star_state
from .zeldovich import PlaneWavePancake

__all__ = ["eds", "RiemannSolution", "sample", "solve", "star_state", "PlaneWavePancake"]
