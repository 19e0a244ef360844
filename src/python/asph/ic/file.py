"""Users' own initial conditions: ``ic = 'file'`` with ``&ic_file path = '...'``.

Three HDF5 layouts are read (docs/snapshot-format.md, "Initial conditions from a file"):

* **asph's own** (``/Header/Dimension`` and ``/Scene``: a snapshot or an IC file written by
  `asph ic`, `asph run` or asphpm): ``SmoothingLength`` is asph's Gaussian h, values are
  the scene's code variables; the ASPH ``SmoothingTensor`` is kept.
* **SWIFT's** IC files (``/Header/BoxSize``, optionally ``Dimension``; ``/PartType0``
  with ``Coordinates``, ``Velocities``, ``Masses``, ``ParticleIDs``, ``InternalEnergy``,
  ``SmoothingLength``): SWIFT's h is twice the kernel's standard deviation per axis, so
  asph's Gaussian h = h_SWIFT / sqrt(2).  Marked by the absence of ``/Scene`` and the
  presence of ``Dimension``, a ``/Units`` group with SWIFT's names, or no ``MassTable``.
* **GADGET-4's** IC files (``MassTable`` non-zero for a type without ``Masses``; a scalar
  ``BoxSize``; ``SmoothingLength`` optional and, when given, the cubic spline's support
  radius H: h = sqrt(2) H / sqrt(40/3)).

Without a smoothing length the gas starts from h = h_factor (V/N)^(1/D), the mean spacing
(the engine then adapts h to the density).  A foreign file's values are taken as the
scene's code variables (PHYSICS.md §1.6 with expansion: comoving x, p = a^2 dx/dt, u~);
its box must be the scene's.  Every check of an IC applies (counts for the scene's
species, missing datasets, shapes, NaN, particles outside the box, unique ids) before the
engine starts, each with a message naming the file and the dataset or particle.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from .. import InitialConditionError
from ..scene import Scene
from .particles import DMParticles, GasParticles, InitialParticles

#: support radius / standard deviation of the 3D cubic spline (GADGET's SmoothingLength)
CUBIC_SUPPORT_PER_SIGMA = math.sqrt(40.0 / 3.0)


def ic_path(scene: Scene) -> Path:
    """The scene's IC file; a relative path is relative to the scene file's directory."""
    path = Path(scene["ic_file"]["path"])
    if not path.is_absolute() and scene.path is not None:
        path = Path(scene.path).parent / path
    return path


def _layout(f: Any) -> str:
    hdr = f["Header"].attrs
    if "Scene" in f and "Dimension" in hdr:
        return "asph"
    masses_missing = any(f"PartType{k}" in f and "Masses" not in f[f"PartType{k}"] for k in range(6))
    if masses_missing or np.ndim(hdr.get("BoxSize", 0.0)) == 0 and "Dimension" not in hdr:
        return "gadget"
    return "swift"


def read_ic_file(scene: Scene) -> InitialParticles:
    """The particles of ``ic = 'file'``, checked against the scene (InitialConditionError)."""
    import h5py

    path = ic_path(scene)
    where = f"&ic_file path = '{path}'"
    if not path.is_file():
        raise InitialConditionError(f"{where}: the file does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise InitialConditionError(f"{where}: not an HDF5 file") from None
    with f:
        if "Header" not in f:
            raise InitialConditionError(f"{where}: no /Header group (not a GADGET, SWIFT or asph IC file)")
        layout = _layout(f)
        hdr = f["Header"].attrs
        ndim = scene.ndim
        dim = int(np.ravel(hdr["Dimension"])[0]) if "Dimension" in hdr else 3
        if dim != ndim:
            raise InitialConditionError(f"{where} is {dim}D ({layout} layout); the scene has ndim = {ndim}")
        box = np.ravel(np.asarray(hdr.get("BoxSize", np.nan), dtype=np.float64))
        box = np.repeat(box, 3) if box.size == 1 else box
        want = np.asarray(scene["box"]["size"][:ndim], dtype=np.float64)
        if box.size < ndim or not np.allclose(box[:ndim], want, rtol=1e-12, atol=0.0):
            raise InitialConditionError(f"{where}: Header/BoxSize = {box[:ndim].tolist()} differs from the "
                                        f"scene's &box size = {want.tolist()}")
        if layout == "asph" and "Periodic" in hdr and bool(np.ravel(hdr["Periodic"])[0]) != scene["box"]["periodic"]:
            raise InitialConditionError(f"{where}: Header/Periodic differs from the scene's &box periodic")
        mass_table = np.ravel(np.asarray(hdr.get("MassTable", np.zeros(6)), dtype=np.float64))
        counts = np.ravel(np.asarray(hdr.get("NumPart_ThisFile", hdr.get("NumPart_Total", np.zeros(6))),
                                     dtype=np.int64))
        hydro = scene["physics"]["hydro"] != "none"
        dark = bool(scene["physics"]["dark_matter"])
        for k, (wanted, name, key) in enumerate(((hydro, "gas", "hydro"), (dark, "dark-matter", "dark_matter"))):
            if wanted and counts[k] < 1:
                raise InitialConditionError(f"{where} has no {name} particles (PartType{k}), and the scene has "
                                            f"&physics {key}")
            if not wanted and counts[k] > 0:
                raise InitialConditionError(f"{where} has {counts[k]} {name} particles (PartType{k}), and the "
                                            f"scene has no {key}")
        if counts[2:].any():
            raise InitialConditionError(f"{where} has particles of types 2-5 (asph has gas and dark matter only)")

        def dataset(k: int, name: str, n: int, vector: bool = False, required: bool = True) -> np.ndarray | None:
            group = f"PartType{k}"
            if group not in f or name not in f[group]:
                if name == "Masses" and mass_table[k] > 0:
                    return np.full(n, mass_table[k])
                if required:
                    raise InitialConditionError(f"{where}: dataset /{group}/{name} is missing")
                return None
            arr = np.asarray(f[group][name][()])
            if vector:
                arr = arr.reshape(n, -1) if arr.ndim == 1 and ndim == 1 else arr
                if arr.ndim != 2 or arr.shape[0] != n or not ndim <= arr.shape[1] <= 3:
                    raise InitialConditionError(f"{where}: /{group}/{name} has shape {arr.shape}, expected "
                                                f"({n}, {ndim}) or ({n}, 3)")
                if np.any(arr[:, ndim:] != 0.0):
                    raise InitialConditionError(f"{where}: /{group}/{name} has non-zero columns beyond "
                                                f"ndim = {ndim}")
                return np.ascontiguousarray(arr[:, :ndim], dtype=np.float64)
            if arr.shape != (n,):
                raise InitialConditionError(f"{where}: /{group}/{name} has shape {arr.shape}, expected ({n},)")
            return arr

        def ids(k: int, n: int, first: int) -> np.ndarray:
            got = dataset(k, "ParticleIDs", n, required=False)
            if got is None:
                return np.arange(first, first + n, dtype=np.int64)
            if got.dtype.kind not in "iu":
                raise InitialConditionError(f"{where}: /PartType{k}/ParticleIDs are not integers")
            return got.astype(np.int64)

        out = InitialParticles()
        if hydro:
            n = int(counts[0])
            x, v = dataset(0, "Coordinates", n, True), dataset(0, "Velocities", n, True)
            m = dataset(0, "Masses", n).astype(np.float64)
            u = dataset(0, "InternalEnergy", n).astype(np.float64)
            h_file = dataset(0, "SmoothingLength", n, required=(layout == "asph"))
            if h_file is None:
                volume = float(np.prod(want))
                h = np.full(n, float(scene["smoothing"]["h_factor"]) * (volume / n) ** (1.0 / ndim))
            elif layout == "asph":
                h = h_file.astype(np.float64)
            elif layout == "swift":
                h = h_file.astype(np.float64) / math.sqrt(2.0)          # 2 sigma -> Gaussian h
            else:
                h = h_file.astype(np.float64) * math.sqrt(2.0) / CUBIC_SUPPORT_PER_SIGMA   # support -> h
            tensor = None
            if layout == "asph" and scene["physics"]["hydro"] == "asph" and "SmoothingTensor" in f["PartType0"]:
                tensor = np.asarray(f["PartType0/SmoothingTensor"][()], dtype=np.float64)
                if tensor.shape != (n, ndim, ndim):
                    raise InitialConditionError(f"{where}: /PartType0/SmoothingTensor has shape {tensor.shape}")
            out.gas = GasParticles(x=x, v=v, m=m, u=u, h=h, ids=ids(0, n, 1), H=tensor)
        if dark:
            n = int(counts[1])
            out.dm = DMParticles(x=dataset(1, "Coordinates", n, True), v=dataset(1, "Velocities", n, True),
                                 m=dataset(1, "Masses", n).astype(np.float64), ids=ids(1, n, int(counts[0]) + 1))
    for part, kind in ((out.gas, "gas"), (out.dm, "dark-matter")):
        if part is not None:
            try:
                part.check(scene["box"]["size"], scene["box"]["periodic"])
            except InitialConditionError as exc:
                raise InitialConditionError(f"{where}: {exc}") from None
    return out
