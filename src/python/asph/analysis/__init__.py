"""Measurements: arrays in, numbers out. Nothing here runs or reads the engine (asph.probes
hands a running Simulation's arrays over); the truth measured against comes from
asph.reference.

* :mod:`.errors`: error norms of shock tubes, plane waves, linear modes, the 1D pancake and
  the Sedov blast against their references (the names below);
* :mod:`.pancake2d`: the 2D plane-wave pancake folded onto its normal, its metrics and
  Layzer-Irvine with an independent numpy PM;
* :mod:`.hdm2d`: the 2D HDM universe: power spectra, temperatures, the pancake fit.
"""
from .errors import (LOG_VIEW_DMIN, LOG_VIEW_SAMPLES, PancakeError, PlaneWaveError, ShockTubeError, along_normal,
                     blast_shock_radius, lattice_positions, mode_amplitude, pancake_errors, pancake_lagrangian,
                     pancake_log_view, plane_wave_errors, plane_wave_reference, shocktube_exact, shocktube_l1)

__all__ = ["LOG_VIEW_DMIN", "LOG_VIEW_SAMPLES", "pancake_log_view", "PancakeError", "PlaneWaveError", "ShockTubeError", "along_normal", "blast_shock_radius",
           "lattice_positions", "mode_amplitude", "pancake_errors", "pancake_lagrangian", "plane_wave_errors",
           "plane_wave_reference", "shocktube_exact", "shocktube_l1"]
