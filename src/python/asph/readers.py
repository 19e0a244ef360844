"""Open an asph snapshot in yt or pynbody where no file layout can do it (docs/readers.md).

swiftsimio reads every snapshot as it is (``swiftsimio.load(path)``), and pynbody reads 3D
snapshots (``pynbody.load(path)``, its SWIFT reader).  What remains:

* **yt**: its SWIFT frontend (yt 4.4) converts SWIFT's one-element attribute arrays with
  ``float()``/``int()``, which NumPy >= 2.4 refuses (so it fails on SWIFT's own files too),
  and its GADGET frontend needs a scalar ``BoxSize`` (no non-cubic box) and ignores
  ``/Units``.  :func:`yt_load` gives yt the physical arrays of :func:`asph.snapshot.read`
  through ``yt.load_particles``, with the box, periodicity, time and cosmology.
* **pynbody**: its SWIFT reader is 3D only.  :func:`pynbody_load` builds a pynbody snapshot
  from the same arrays for any dimension.

Both use CGS physical values (proper positions, peculiar velocities) and give each reader
the smoothing length its cubic-spline kernel expects for asph's Gaussian: the same
per-axis standard deviation sigma = h/sqrt(2) (SWIFT's ``SmoothingLengths`` is 2 sigma).
yt's kernel reaches zero at its smoothing length, so yt gets the support radius
H = 3.651 sigma; pynbody's reaches zero at twice its smoothing length, so it gets H/2.
1D and 2D runs appear in 3D with zero coordinates beyond ``ndim`` and the file's unit
extent there (``BoxSize`` is 1 in code units beyond ``ndim``); their masses are per unit
area (2D) or length (1D) of the code length unit.
"""
from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from .snapshot import Physical, read

#: Support radius / sigma of the M4 cubic spline in 3D (yt's and pynbody's kernel): its
#: per-axis variance is 3 H^2/40, so H = sqrt(40/3) sigma = 3.6515 sigma.
CUBIC_SUPPORT_PER_SIGMA = math.sqrt(40.0 / 3.0)


def _sigma(snap: Physical) -> np.ndarray:
    """The per-axis standard deviation of asph's kernel exp(-r^2/h^2): h/sqrt(2)."""
    return snap.gas["SmoothingLength"] / math.sqrt(2.0)


def _pad(x: np.ndarray) -> np.ndarray:
    out = np.zeros((x.shape[0], 3))
    out[:, : x.shape[1]] = x
    return out


def yt_load(path: str | os.PathLike) -> Any:
    """The snapshot as a yt dataset (``yt.load_particles``) in CGS: gas as ``PartType0``
    (an SPH particle type with density, smoothing length, internal energy, temperature),
    dark matter as ``PartType1``; the box, periodicity, cosmic time and, with expansion, the
    redshift and the EdS cosmology set on the dataset."""
    import yt

    snap = read(path)
    data: dict[tuple[str, str], Any] = {}
    for ptype, part in (("PartType0", snap.gas), ("PartType1", snap.dm)):
        if not part:
            continue
        x, v = _pad(part["Coordinates"]), _pad(part["Velocities"])
        for k, axis in enumerate("xyz"):
            data[ptype, f"particle_position_{axis}"] = (x[:, k], "cm")
            data[ptype, f"particle_velocity_{axis}"] = (v[:, k], "cm/s")
        data[ptype, "particle_mass"] = (part["Masses"], "g")
        data[ptype, "particle_index"] = part["ParticleIDs"].astype(np.int64)
    if snap.gas:
        g = snap.gas
        data["PartType0", "density"] = (g["Density"], "g/cm**3")
        data["PartType0", "smoothing_length"] = (CUBIC_SUPPORT_PER_SIGMA * _sigma(snap), "cm")
        data["PartType0", "specific_thermal_energy"] = (g["InternalEnergy"], "erg/g")
        data["PartType0", "temperature"] = (g["Temperatures"], "K")
    extent = snap.box_size3
    periodic = tuple([snap.periodic] * snap.ndim + [True] * (3 - snap.ndim))
    ds = yt.load_particles(data, length_unit=1.0, mass_unit=1.0, time_unit=1.0, velocity_unit=1.0,
                           bbox=np.array([[0.0, e] for e in extent]), sim_time=snap.time,
                           periodicity=periodic, unit_system="cgs", dataset_name=str(path))
    ds.parameters["asph_dimension"] = snap.ndim
    ds.parameters["asph_scale_factor"] = snap.scale_factor
    if snap.cosmology is not None:
        c = snap.cosmology
        ds.cosmological_simulation = 1
        ds.current_redshift = snap.redshift
        ds.omega_matter = float(c["Omega_m"])
        ds.omega_lambda = float(c["Omega_lambda"])
        ds.hubble_constant = float(c["h"])
    return ds


def pynbody_load(path: str | os.PathLike) -> Any:
    """The snapshot as a pynbody ``SimSnap`` in CGS for any dimension: ``gas`` with ``pos``,
    ``vel``, ``mass``, ``iord``, ``rho``, ``u``, ``temp``, ``smooth``; ``dm`` with the first
    four; properties ``time``, ``a``, ``z``, ``boxsize`` and, with expansion, ``h``,
    ``omegaM0``, ``omegaL0``, ``omegaB0``."""
    import pynbody
    from pynbody.array import SimArray

    snap = read(path)
    sim = pynbody.new(gas=snap.counts["gas"], dm=snap.counts["dm"], order="gas,dm")
    for family, part in ((sim.gas, snap.gas), (sim.dm, snap.dm)):
        if not part:
            continue
        family["pos"] = SimArray(_pad(part["Coordinates"]), "cm")
        family["vel"] = SimArray(_pad(part["Velocities"]), "cm s**-1")
        family["mass"] = SimArray(part["Masses"], "g")
        family["iord"] = part["ParticleIDs"].astype(np.int64)
    if snap.gas:
        g = snap.gas
        sim.gas["rho"] = SimArray(g["Density"], "g cm**-3")
        sim.gas["u"] = SimArray(g["InternalEnergy"], "erg g**-1")
        sim.gas["temp"] = SimArray(g["Temperatures"], "K")
        # pynbody's cubic spline reaches zero at twice `smooth`
        sim.gas["smooth"] = SimArray(0.5 * CUBIC_SUPPORT_PER_SIGMA * _sigma(snap), "cm")
    extent = snap.box_size3
    sim.properties["time"] = pynbody.units.Unit(f"{float(snap.time)!r} s")
    sim.properties["a"] = snap.scale_factor
    sim.properties["z"] = snap.redshift
    sim.properties["boxsize"] = pynbody.units.Unit(f"{float(extent[0])!r} cm")
    sim.properties["asph_dimension"] = snap.ndim
    sim.properties["asph_box"] = extent
    if snap.cosmology is not None:
        c = snap.cosmology
        sim.properties.update({"h": float(c["h"]), "omegaM0": float(c["Omega_m"]),
                               "omegaL0": float(c["Omega_lambda"]), "omegaB0": float(c["Omega_b"])})
    return sim
