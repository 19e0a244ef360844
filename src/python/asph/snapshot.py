"""Snapshots and initial-condition files: HDF5 in SWIFT's layout, with GADGET's names beside.

One layout for both drivers (docs/snapshot-format.md lists every group, dataset and
attribute, and why SWIFT's conventions): the Python driver writes it here with h5py, the
standalone program ``asphpm`` with the HDF5 Fortran API (src/fortran/io/asph_snapshot.f90),
and a test (tests/unit/test_snapshot.py) checks that the two files agree in groups,
datasets, dtypes, shapes and attributes.

* The metadata groups are one table, :func:`layout` (group -> attribute -> value, dtype),
  that asphpm repeats: ``/Header`` (GADGET's scalars, SWIFT's one-element ``Time`` = cosmic
  time, ``Scale-factor``, ``Redshift``, ``Dimension``), ``/Units`` and
  ``/InternalCodeUnits`` (SWIFT's five names), ``/Parameters`` (GADGET-4's and SWIFT's
  keys), ``/Policy``, ``/HydroScheme``, ``/Cosmology`` (always), ``/SubgridScheme``;
  then ``/Scene`` (the resolved scene) and ``/Code`` (provenance and timers).
* The particle datasets are one table per type, :data:`GAS_FIELDS` and :data:`DM_FIELDS`:
  float64, positions and velocities always with 3 columns (zeros beyond ``Dimension``), ids
  uint64, SWIFT's unit attributes on each; SWIFT's plural names as hard links; two datasets
  the writer derives (``SmoothingLengths``, ``Temperatures``).

Strings are fixed-length ASCII, null-padded (what h5py writes for ``numpy.bytes_`` and what
the Fortran writer can write too); booleans in ``/Scene`` are h5py's enum bool.
A file is written under ``path + '.tmp'`` and renamed over ``path`` at the very end.
:func:`read_snapshot` gives the stored values, :func:`read` physical CGS arrays.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["Snapshot", "Physical", "write_snapshot", "write_ic", "read_snapshot", "read", "summarise",
           "scene_attributes", "active_physics_text", "GAS_FIELDS", "DM_FIELDS"]

N_TYPES = 6
TMP_SUFFIX = ".tmp"
CGS_KEY = "Conversion factor to CGS (not including cosmological corrections)"
UNIT_EXPONENT_KEYS = ("U_L exponent", "U_M exponent", "U_t exponent", "U_I exponent", "U_T exponent")
UNIT_KEYS = ("UnitLength_in_cm", "UnitMass_in_g", "UnitVelocity_in_cm_per_s", "UnitTime_in_s",
             "UnitCurrent_in_cgs", "UnitTemp_in_cgs")
#: /Units and /InternalCodeUnits hold exactly SWIFT's five names (swiftsimio refuses others);
#: GADGET's names are in /Parameters.
SWIFT_UNIT_KEYS = {"UnitMass_in_g": "Unit mass in cgs (U_M)", "UnitLength_in_cm": "Unit length in cgs (U_L)",
                   "UnitTime_in_s": "Unit time in cgs (U_t)", "UnitCurrent_in_cgs": "Unit current in cgs (U_I)",
                   "UnitTemp_in_cgs": "Unit temperature in cgs (U_T)"}
#: The mean molecular weight of the Temperatures dataset (asph's temperatures: PHYSICS.md §1.6).
MEAN_MOLECULAR_WEIGHT = 1.0

#: Gamma for the pressure's scale-factor exponent when the scene does not say.
DEFAULT_GAMMA = 5.0 / 3.0


@dataclass(frozen=True)
class Field:
    """One particle dataset: its shape, dimension, comoving scale-factor exponent and meaning.

    ``dims`` are the exponents of (length, mass, time, current, temperature) units.
    ``a_exp`` is the exponent of the scale factor a that turns the stored (code) value
    into a physical one in a comoving run; ``None`` means -3 gamma (the pressure).  In a
    static box every a-scale exponent is written as 0.
    """

    kind: str  # 'scalar' (n,) | 'vector' (n, 3) | 'tensor' (n, ndim, ndim) | 'ids' (n,) uint64 | 'bins' (n,) int32
    dims: tuple[int, int, int, int, int]
    a_exp: float | None
    description: str
    required: bool = False
    #: a second name for the same dataset (an HDF5 hard link): SWIFT's plural names for the
    #: GADGET names asph has always used, so that both families of readers find it
    alias: str = ""
    #: computed by the writer from the other datasets (both writers, the same operations);
    #: a value given to the writer is ignored
    derived: bool = False


L, M, T = (1, 0, 0, 0, 0), (0, 1, 0, 0, 0), (0, 0, 1, 0, 0)
NONE = (0, 0, 0, 0, 0)

#: Datasets of /PartType0.  The Fortran writer (asph_snapshot.f90, field_info) carries the
#: same table; the layout test compares the two files.
GAS_FIELDS: dict[str, Field] = {
    "Coordinates": Field("vector", (1, 0, 0, 0, 0), 1.0,
                         "Comoving positions (proper in a static box); 3 columns, those beyond "
                         "Header/Dimension are zero", required=True),
    "Velocities": Field("vector", (1, 0, -1, 0, 0), -1.0,
                        "Velocities dx/dt in a static box; in comoving runs the canonical momentum "
                        "per unit mass a^2 dx/dt; 3 columns, those beyond Header/Dimension are zero",
                        required=True),
    "Masses": Field("scalar", (0, 1, 0, 0, 0), 0.0, "Particle masses", required=True),
    "ParticleIDs": Field("ids", NONE, 0.0, "Unique particle identifiers", required=True),
    "InternalEnergy": Field("scalar", (2, 0, -2, 0, 0), -2.0,
                            "Specific internal energy u (comoving runs: a^2 times the proper value)",
                            required=True, alias="InternalEnergies"),
    "Density": Field("scalar", (-3, 1, 0, 0, 0), -3.0,
                     "SPH density by kernel summation (comoving runs: a^3 times the proper value)",
                     alias="Densities"),
    "SmoothingLength": Field("scalar", (1, 0, 0, 0, 0), 1.0,
                             "asph's smoothing length h of the Gaussian kernel exp(-r^2/h^2), truncated at 3h "
                             "(ASPH: geometric mean of the axes); not GADGET's support radius",
                             required=True),
    "SmoothingLengths": Field("scalar", (1, 0, 0, 0, 0), 1.0,
                              "SWIFT's smoothing length: twice the kernel's standard deviation per axis, "
                              "sqrt(2) SmoothingLength for asph's Gaussian (any SWIFT kernel with this h has "
                              "the same width)", derived=True),
    "Temperatures": Field("scalar", (0, 0, 0, 0, 1), 0.0,
                          "Gas temperature T = mu (gamma - 1) u m_p/k_B, physical, with mu = 1 "
                          "(HydroScheme/Mean molecular weight); in a static box (gamma - 1) u",
                          derived=True),
    "Pressure": Field("scalar", (-1, 1, -2, 0, 0), None,
                      "Pressure (gamma - 1) rho u of the last force evaluation "
                      "(comoving runs: a^(3 gamma) times the proper value)", alias="Pressures"),
    "ViscosityOn": Field("scalar", NONE, 0.0, "Shock-tracking viscosity switch: 1 on, 0 off"),
    "SmoothingTensor": Field("tensor", (1, 0, 0, 0, 0), 1.0,
                             "ASPH smoothing tensor H (length units, ndim x ndim per particle)"),
    "TimeBin": Field("bins", NONE, 0.0, "Time bin k of the step dt_max/2^k the particle is on "
                     "(timestep = bins, docs/timebins.md)"),
}

#: Datasets of /PartType1 (dark matter).
DM_FIELDS: dict[str, Field] = {k: GAS_FIELDS[k] for k in ("Coordinates", "Velocities", "Masses", "ParticleIDs",
                                                          "TimeBin")}


# ------------------------------------------------------------------------------ attributes
def _attr_value(value: Any) -> Any:
    """A Python value as the HDF5 attribute both writers produce (see the module doc)."""
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    if isinstance(value, (int, np.integer)):
        return np.int64(value)
    if isinstance(value, (float, np.floating)):
        return np.float64(value)
    if isinstance(value, str):
        return np.bytes_(value.encode("utf-8"))
    if isinstance(value, (bytes, np.bytes_)):
        return np.bytes_(value)
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.asarray(value)
        if arr.size == 0:
            return np.zeros(0, dtype=np.float64)
        if arr.dtype.kind == "b":
            return arr.astype(np.bool_)
        if arr.dtype.kind in "iu":
            return arr.astype(np.int64)
        if arr.dtype.kind == "f":
            return arr.astype(np.float64)
        if arr.dtype.kind in "US":
            return np.array([s.encode("utf-8") if isinstance(s, str) else bytes(s) for s in arr.ravel()],
                            dtype=np.bytes_).reshape(arr.shape)
    raise TypeError(f"cannot store {value!r} ({type(value).__name__}) as an HDF5 attribute")


def _set(obj: Any, name: str, value: Any, dtype: Any | None = None) -> None:
    if dtype is not None:
        obj.attrs.create(name, np.asarray(value, dtype=dtype))
    else:
        obj.attrs.create(name, _attr_value(value))


def _from_attr(value: Any, unwrap: bool = True) -> Any:
    """An attribute as read by h5py, as plain Python (strings decoded, scalars unwrapped)."""
    if isinstance(value, (bytes, np.bytes_)):
        return bytes(value).decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "S":
            return [bytes(s).decode("utf-8", errors="replace") for s in value.ravel()]
        if value.shape == (1,) and unwrap:   # SWIFT's one-element "scalars"
            return value[0].item()
        return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def _flat_value(where: str, value: Any) -> Any:
    if isinstance(value, str):
        return value.rstrip()
    if isinstance(value, (bool, int, float)):
        return value
    if isinstance(value, list):
        if all(isinstance(v, bool) for v in value):
            return np.array(value, dtype=np.bool_)
        if all(isinstance(v, str) for v in value):
            return [v.rstrip() for v in value]
        if all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return np.array(value, dtype=np.int64)
        if all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in value):
            return np.array([math.nan if v is None else float(v) for v in value], dtype=np.float64)
    raise ValueError(f"scene key {where} = {value!r}: not storable as a snapshot attribute")


def scene_attributes(text: str) -> dict[str, Any]:
    """The /Scene attributes of a namelist text: one ``group.key`` per key, lower case.

    Strings lose trailing blanks; logicals become bools; integers int64; reals float64;
    a key with several values an array (all reals if reals and integers mix).  The Fortran
    writer applies the same rule to the same text (asph_nml_flatten.f90).
    """
    import f90nml

    nml = f90nml.reads(text)
    out: dict[str, Any] = {}
    for group, keys in nml.items():
        if not isinstance(keys, Mapping):
            raise ValueError(f"scene group &{group} appears more than once")
        for key, value in keys.items():
            out[f"{group.lower()}.{key.lower()}"] = _flat_value(f"&{group} {key}", value)
    return out


def active_physics_text(scene_attrs: Mapping[str, Any]) -> str:
    """The one-line list of active operators (as asph_physics' describe_physics writes it)."""
    def get(key: str, default: str) -> str:
        value = scene_attrs.get(f"physics.{key}", default)
        return value.decode() if isinstance(value, bytes) else str(value)
    dm = bool(scene_attrs.get("physics.dark_matter", False))
    return (f"hydro={get('hydro', 'sph')} viscosity={get('viscosity', 'monaghan')} "
            f"gravity={get('gravity', 'none')} expansion={get('expansion', 'none')} "
            f"dark_matter={'yes' if dm else 'no'}")


# ------------------------------------------------------------------------------ writing
def _prepare(part: str, data: Mapping[str, Any], table: Mapping[str, Field], ndim: int) -> dict[str, np.ndarray]:
    """Check one particle type's arrays and put them into the stored shapes and dtypes."""
    data = {k: v for k, v in data.items() if not (k in table and table[k].derived)}
    unknown = sorted(set(data) - set(table))
    if unknown:
        raise ValueError(f"{part}: unknown dataset(s) {unknown}; known: {sorted(table)}")
    missing = [k for k, f in table.items() if f.required and k not in data]
    if missing:
        raise ValueError(f"{part}: missing dataset(s) {missing}")
    n = int(np.asarray(data["Masses"]).shape[0])
    if n >= 2**32:
        raise ValueError(f"{part}: {n} particles do not fit the uint32 NumPart_ThisFile of one file")
    out: dict[str, np.ndarray] = {}
    for name in table:
        if name not in data or table[name].derived:
            continue
        spec = table[name]
        arr = np.asarray(data[name])
        if spec.kind == "vector":
            if arr.ndim == 1 and ndim == 1:
                arr = arr[:, None]
            if arr.shape != (n, ndim) and arr.shape != (n, 3):
                raise ValueError(f"{part}/{name}: shape {arr.shape}, expected ({n}, {ndim})")
            stored = np.zeros((n, 3), dtype=np.float64)
            stored[:, : arr.shape[1]] = arr
            if arr.shape[1] == 3 and ndim < 3 and np.any(arr[:, ndim:] != 0):
                raise ValueError(f"{part}/{name}: columns beyond ndim = {ndim} must be zero")
        elif spec.kind == "tensor":
            if arr.shape != (n, ndim, ndim):
                raise ValueError(f"{part}/{name}: shape {arr.shape}, expected ({n}, {ndim}, {ndim})")
            stored = np.ascontiguousarray(arr, dtype=np.float64)
        elif spec.kind == "ids":
            if arr.shape != (n,) or arr.dtype.kind not in "iu":
                raise ValueError(f"{part}/{name}: expected {n} integers, got {arr.dtype} {arr.shape}")
            if arr.dtype.kind == "i" and n and arr.min() < 0:
                raise ValueError(f"{part}/{name}: particle ids must not be negative")
            stored = arr.astype(np.uint64)
        elif spec.kind == "bins":
            if arr.shape != (n,) or arr.dtype.kind not in "iu":
                raise ValueError(f"{part}/{name}: expected {n} integers, got {arr.dtype} {arr.shape}")
            stored = arr.astype(np.int32)
        else:
            if arr.shape != (n,):
                raise ValueError(f"{part}/{name}: shape {arr.shape}, expected ({n},)")
            stored = np.ascontiguousarray(arr, dtype=np.float64)
        out[name] = stored
    return out


def _units(units: Mapping[str, float] | None) -> dict[str, float]:
    u = {k: 1.0 for k in UNIT_KEYS}
    if units:
        unknown = sorted(set(units) - set(UNIT_KEYS))
        if unknown:
            raise ValueError(f"units: unknown key(s) {unknown}; known: {list(UNIT_KEYS)}")
        u.update({k: float(v) for k, v in units.items()})
        if "UnitTime_in_s" not in units:
            u["UnitTime_in_s"] = u["UnitLength_in_cm"] / u["UnitVelocity_in_cm_per_s"]
    return u


def _cgs_factor(dims: tuple[int, ...], u: Mapping[str, float]) -> float:
    """prod base^e, multiplied (or divided) out one factor at a time: the Fortran writer
    (asph_snapshot.f90, dataset_attributes) does the same operations, so both store the
    same double."""
    base = (u["UnitLength_in_cm"], u["UnitMass_in_g"], u["UnitTime_in_s"], u["UnitCurrent_in_cgs"],
            u["UnitTemp_in_cgs"])
    factor = 1.0
    for b, e in zip(base, dims):
        for _ in range(abs(int(e))):
            factor = factor * b if e > 0 else factor / b
    return float(factor)


def _one(value: Any, dtype: Any) -> np.ndarray:
    """A scalar as SWIFT stores it: a one-element array (swiftsimio and pynbody index [0])."""
    return np.asarray([value], dtype=dtype)


def cosmic_time(a: float) -> float:
    """EdS cosmic time t = (2/3) a^(3/2) in units of 1/H0 (PHYSICS.md §1.6): SWIFT's
    Header/Time.  asphpm (asph_snapshot.f90) computes it with the same operations."""
    return (2.0 / 3.0) * a * math.sqrt(a)


def _derived(arrays: Mapping[str, np.ndarray], gamma: float, t_unit_k: float, a: float) -> dict[str, np.ndarray]:
    """The writer-computed gas datasets (Field.derived), the same operations as asphpm's."""
    h = arrays["SmoothingLength"]
    u = arrays["InternalEnergy"]
    # SWIFT's h is twice the kernel's per-axis standard deviation (Dehnen & Aly 2012); for
    # exp(-r^2/h^2) that is sqrt(2) h (the 3h truncation changes it by 1e-4)
    out = {"SmoothingLengths": h * math.sqrt(2.0),
           "Temperatures": MEAN_MOLECULAR_WEIGHT * (gamma - 1.0) * u * t_unit_k / (a * a)}
    return out


def _write_part(f: Any, group: str, arrays: Mapping[str, np.ndarray], table: Mapping[str, Field],
                u: Mapping[str, float], comoving: bool, gamma: float) -> None:
    g = f.create_group(group)
    for name, spec in table.items():
        if name not in arrays:
            continue
        d = g.create_dataset(name, data=arrays[name])
        a_exp = 0.0
        if comoving:
            a_exp = -3.0 * gamma if spec.a_exp is None else spec.a_exp
        d.attrs.create("a-scale exponent", _one(a_exp, np.float64))
        d.attrs.create("h-scale exponent", _one(0.0, np.float64))
        d.attrs.create(CGS_KEY, _one(_cgs_factor(spec.dims, u), np.float64))
        for key, e in zip(UNIT_EXPONENT_KEYS, spec.dims):
            d.attrs.create(key, _one(float(e), np.float64))
        d.attrs.create("Value stored as physical", _one(0, np.int32))
        d.attrs.create("Property can be converted to comoving", _one(1, np.int32))
        _set(d, "Description", spec.description)
        if spec.alias:
            g[spec.alias] = d   # a hard link: one dataset, two names


F64, I32, U32, STR = np.float64, np.int32, np.uint32, None


def layout(*, ndim: int, box3: np.ndarray, periodic: bool, time: float, redshift: float, counts: np.ndarray,
           units: Mapping[str, float], cosmo: Mapping[str, float] | None,
           gamma: float, steps: int = 0) -> dict[str, dict[str, tuple[Any, Any]]]:
    """Every metadata group but /Scene and /Code: group -> attribute -> (value, dtype).

    One table (docs/snapshot-format.md) that asphpm's writer (asph_snapshot.f90) repeats in
    the same order; a new attribute is one line here and one there.  SWIFT's keys are
    one-element arrays (swiftsimio and pynbody read them with [0]); GADGET's are scalars.
    ``time`` is the state's time (the scale factor with expansion).
    """
    comoving = cosmo is not None
    c = dict(cosmo or {})
    a = time if comoving else 1.0
    swift_units = {name: (_one(units[key], F64), None) for key, name in SWIFT_UNIT_KEYS.items()}
    header: dict[str, tuple[Any, Any]] = {
        "BoxSize": (box3, F64),
        "Time": (_one(cosmic_time(a) if comoving else time, F64), None),   # SWIFT: cosmic time
        "Scale-factor": (_one(a, F64), None),
        "Redshift": (_one(redshift, F64), None),
        "NumPart_ThisFile": (counts, U32),
        "NumPart_Total": (counts % 2**32, U32),
        "NumPart_Total_HighWord": (counts // 2**32, U32),
        "MassTable": (np.zeros(N_TYPES), F64),
        "NumFilesPerSnapshot": (_one(1, I32), None),
        "Dimension": (_one(ndim, I32), None),
        "Flag_Entropy_ICs": (0, I32),
        "Flag_Cooling": (0, I32),
        "Flag_Sfr": (0, I32),
        "Flag_Feedback": (0, I32),
        "Flag_DoublePrecision": (1, I32),
        "Omega0": (c.get("Omega0", 0.0), F64),
        "OmegaLambda": (c.get("OmegaLambda", 0.0), F64),
        "HubbleParam": (c.get("HubbleParam", 1.0), F64),
        "Periodic": (int(bool(periodic)), I32),
        "StepCount": (int(steps), np.int64),          # steps the engine took to reach Time
    }
    parameters: dict[str, tuple[Any, Any]] = {
        "ComovingIntegrationOn": (int(comoving), I32),
        "Omega0": (c.get("Omega0", 0.0), F64),
        "OmegaLambda": (c.get("OmegaLambda", 0.0), F64),
        "OmegaBaryon": (c.get("OmegaBaryon", 0.0), F64),
        "HubbleParam": (c.get("HubbleParam", 1.0), F64),
        "Hubble": (c.get("Hubble", 0.0), F64),
        **{key: (units[key], F64) for key in UNIT_KEYS[:3]},
        "InitialConditions:periodic": (int(bool(periodic)), I32),
    }
    cosmology: dict[str, tuple[Any, Any]] = {"Cosmological run": (_one(int(comoving), I32), None)}
    if comoving:
        parameters.update({"Cosmology:Omega_m": (c["Omega0"], F64), "Cosmology:Omega_lambda": (c["OmegaLambda"], F64),
                           "Cosmology:Omega_b": (c["OmegaBaryon"], F64),
                           "Cosmology:Omega_cdm": (c["Omega0"] - c["OmegaBaryon"], F64),
                           "Cosmology:h": (c["HubbleParam"], F64)})
        cosmology.update({
            "Omega_m": (_one(c["Omega0"], F64), None), "Omega_lambda": (_one(c["OmegaLambda"], F64), None),
            "Omega_b": (_one(c["OmegaBaryon"], F64), None),
            "Omega_cdm": (_one(c["Omega0"] - c["OmegaBaryon"], F64), None),
            "Omega_r": (_one(0.0, F64), None), "Omega_nu_0": (_one(0.0, F64), None),
            "w_0": (_one(-1.0, F64), None), "w_a": (_one(0.0, F64), None),
            "h": (_one(c["HubbleParam"], F64), None), "H0 [internal units]": (_one(c["Hubble"], F64), None),
            "Scale-factor": (_one(a, F64), None), "Redshift": (_one(redshift, F64), None),
            "Time [internal units]": (_one(cosmic_time(a), F64), None),
        })
        for key, value in c.items():   # asph's own: Omega_dm, Box size [Mpc], Temperature unit [K]
            if key not in ("Omega0", "OmegaLambda", "OmegaBaryon", "HubbleParam", "Hubble"):
                cosmology[key] = (_one(value, F64), None)
    return {
        "Header": header,
        "Units": swift_units,
        "InternalCodeUnits": dict(swift_units),   # pynbody's SWIFT reader reads this copy
        "Parameters": parameters,
        "Policy": {"cosmological integration": (_one(int(comoving), I32), None),
                   "hydrodynamics": (_one(int(counts[0] > 0), I32), None)},
        "HydroScheme": {"Adiabatic index": (_one(gamma, F64), None),
                        "Dimension": (_one(ndim, I32), None),
                        "Kernel function": ("Gaussian exp(-r^2/h^2) truncated at 3h", STR),
                        "Mean molecular weight": (_one(MEAN_MOLECULAR_WEIGHT, F64), None)},
        "Cosmology": cosmology,
        "SubgridScheme": {},   # empty: no subgrid physics (SWIFT's readers open it)
    }


def write_snapshot(path: str | os.PathLike, *, ndim: int, box_size: Any, periodic: bool, time: float,
                   redshift: float | None = None, gas: Mapping[str, Any] | None = None,
                   dm: Mapping[str, Any] | None = None, scene_text: str = "",
                   scene_attrs: Mapping[str, Any] | None = None, code: Mapping[str, Any] | None = None,
                   units: Mapping[str, float] | None = None,
                   cosmology: Mapping[str, float] | None = None, steps: int = 0) -> Path:
    """Write one snapshot (or IC file) with h5py; returns the path written.

    ``gas`` / ``dm`` map dataset names (:data:`GAS_FIELDS`, :data:`DM_FIELDS`) to arrays,
    one row per particle; positions and velocities (n, ndim).  ``time`` is the time of the
    state (the scale factor in comoving runs).  ``scene_attrs`` ``None``: derived from
    ``scene_text`` by :func:`scene_attributes`.  ``code``: ``Version``, ``GitRevision``,
    ``ActivePhysics``, ``Driver`` (defaults: the package version, 'unknown', the scene's
    physics, 'python'), timers as ``Timer_<phase>`` keys or a ``timers`` mapping, and any
    further key written as it is.  ``units``: GADGET's ``Unit*`` values (default 1.0, a
    dimensionless run), written under SWIFT's names in /Units and GADGET's in /Parameters.  ``cosmology``: ``Omega0``, ``OmegaLambda``, ``HubbleParam``
    (required), ``OmegaBaryon``, ``Hubble`` (H0 in code units; default 0); None: a static box.
    ``steps``: the steps the engine took to reach ``time`` (/Header StepCount; 0 for an IC file).
    """
    import h5py

    from . import __version__

    path = Path(path)
    if ndim not in (1, 2, 3):
        raise ValueError(f"ndim = {ndim} is not 1, 2 or 3")
    box = np.atleast_1d(np.asarray(box_size, dtype=np.float64))
    if box.shape == (1,) and ndim > 1:
        box = np.repeat(box, ndim)
    if box.shape != (ndim,) or not np.all(box > 0):
        raise ValueError(f"box_size = {box_size!r}: expected {ndim} positive side lengths")
    box3 = np.ones(3, dtype=np.float64)
    box3[:ndim] = box
    if gas is None and dm is None:
        raise ValueError("a snapshot needs gas or dark matter particles")
    gas_arrays = _prepare("PartType0", gas, GAS_FIELDS, ndim) if gas is not None else {}
    dm_arrays = _prepare("PartType1", dm, DM_FIELDS, ndim) if dm is not None else {}
    counts = np.zeros(N_TYPES, dtype=np.uint64)
    if gas is not None:
        counts[0] = gas_arrays["Masses"].shape[0]
    if dm is not None:
        counts[1] = dm_arrays["Masses"].shape[0]

    attrs = dict(scene_attributes(scene_text) if scene_attrs is None else scene_attrs)
    gamma = float(attrs.get("hydro.gamma", DEFAULT_GAMMA))
    u = _units(units)
    comoving = cosmology is not None
    cosmo: dict[str, float] = {}
    if comoving:
        missing = [k for k in ("Omega0", "OmegaLambda", "HubbleParam") if k not in cosmology]
        if missing:
            raise ValueError(f"cosmology: missing {missing}")
        cosmo = {"OmegaBaryon": 0.0, "Hubble": 0.0, **{k: float(v) for k, v in cosmology.items()}}
        if redshift is None:
            redshift = 1.0 / float(time) - 1.0
    if redshift is None:
        redshift = 0.0

    code_attrs: dict[str, Any] = {"Version": __version__, "GitRevision": "unknown",
                                  "ActivePhysics": active_physics_text(attrs), "Driver": "python"}
    for key, value in (code or {}).items():
        if key == "timers":
            code_attrs.update({f"Timer_{k}": float(v) for k, v in value.items()})
        elif key.startswith("Timer_"):
            code_attrs[key] = float(value)
        else:
            code_attrs[key] = value

    scale_factor = float(time) if comoving else 1.0
    if gas is not None:
        t_unit = float(cosmo.get("Temperature unit [K]", 1.0)) if comoving else 1.0
        gas_arrays.update(_derived(gas_arrays, gamma, t_unit, scale_factor))
    groups = layout(ndim=ndim, box3=box3, periodic=periodic, time=float(time), redshift=float(redshift),
                    counts=counts, units=u, cosmo=cosmo if comoving else None, gamma=gamma,
                    steps=steps)

    tmp = Path(str(path) + TMP_SUFFIX)
    try:
        with h5py.File(tmp, "w") as f:
            for name, attrs_of_group in groups.items():
                g = f.create_group(name)
                for key, (value, dtype) in attrs_of_group.items():
                    if isinstance(value, np.ndarray) and dtype is None:
                        g.attrs.create(key, value)      # a one-element array, dtype as made
                    else:
                        _set(g, key, value, dtype)

            g = f.create_group("Scene")
            _set(g, "namelist", scene_text)
            for key, value in attrs.items():
                _set(g, key, value)

            g = f.create_group("Code")
            for key, value in code_attrs.items():
                _set(g, key, value)

            if gas is not None:
                _write_part(f, "PartType0", gas_arrays, GAS_FIELDS, u, comoving, gamma)
            if dm is not None:
                _write_part(f, "PartType1", dm_arrays, DM_FIELDS, u, comoving, gamma)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_ic(path: str | os.PathLike, **kwargs: Any) -> Path:
    """Write an initial-condition file: a snapshot at the start time (same layout, same
    arguments as :func:`write_snapshot`; ``asphpm`` reads it with asph_snapshot's read_ic)."""
    return write_snapshot(path, **kwargs)


# ------------------------------------------------------------------------------ reading
@dataclass
class Snapshot:
    """A snapshot as read back: attributes as plain Python, particle arrays trimmed to ndim."""

    path: Path
    header: dict[str, Any]
    gas: dict[str, np.ndarray] = field(default_factory=dict)
    dm: dict[str, np.ndarray] = field(default_factory=dict)
    scene_text: str = ""
    scene: dict[str, Any] = field(default_factory=dict)
    code: dict[str, Any] = field(default_factory=dict)
    units: dict[str, Any] = field(default_factory=dict)
    parameters: dict[str, Any] = field(default_factory=dict)
    cosmology: dict[str, Any] | None = None

    @property
    def ndim(self) -> int:
        return int(self.header["Dimension"])

    @property
    def time(self) -> float:
        """The state's time as the scene counts it: the scale factor with expansion (SWIFT's
        Header/Time is then the cosmic time), else t."""
        if self.cosmology is not None:
            return float(self.header["Scale-factor"])
        return float(self.header["Time"])

    @property
    def box_size(self) -> np.ndarray:
        return np.asarray(self.header["BoxSize"], dtype=np.float64)[: self.ndim]

    @property
    def periodic(self) -> bool:
        return bool(self.header["Periodic"])

    @property
    def steps(self) -> int:
        """The steps the engine took to reach this snapshot (0 in an IC file)."""
        return int(self.header.get("StepCount", 0))

    @property
    def timers(self) -> dict[str, float]:
        return {k[len("Timer_"):]: float(v) for k, v in self.code.items() if k.startswith("Timer_")}


def _read_part(group: Any, ndim: int) -> dict[str, np.ndarray]:
    """Every dataset of one particle type, once: the SWIFT aliases (hard links) are left out."""
    aliases = {f.alias for f in GAS_FIELDS.values() if f.alias}
    out: dict[str, np.ndarray] = {}
    for name, dset in group.items():
        if name in aliases:
            continue
        arr = dset[()]
        if name in ("Coordinates", "Velocities") and arr.ndim == 2:
            arr = np.ascontiguousarray(arr[:, :ndim])
        out[name] = arr
    return out


def read_snapshot(path: str | os.PathLike) -> Snapshot:
    """Read a snapshot or IC file written by either driver."""
    import h5py

    path = Path(path)
    with h5py.File(path, "r") as f:
        def attrs(name: str) -> dict[str, Any]:
            return {k: _from_attr(v) for k, v in f[name].attrs.items()} if name in f else {}
        header = attrs("Header")
        if "Dimension" not in header:
            raise ValueError(f"{path}: no /Header/Dimension; not an asph snapshot")
        ndim = int(header["Dimension"])
        scene = {k: _from_attr(v, unwrap=False) for k, v in f["Scene"].attrs.items()} if "Scene" in f else {}
        scene_text = scene.pop("namelist", "")
        cosmology = attrs("Cosmology") if "Cosmology" in f else None
        if cosmology is not None and not cosmology.get("Cosmological run", 0):
            cosmology = None
        units = attrs("Units")
        # GADGET's unit names too (from /Parameters and SWIFT's names in /Units)
        params = attrs("Parameters")
        units.update({key: params[key] for key in UNIT_KEYS if key in params})
        units.update({key: units[name] for key, name in SWIFT_UNIT_KEYS.items() if name in units})
        return Snapshot(
            path=path, header=header,
            gas=_read_part(f["PartType0"], ndim) if "PartType0" in f else {},
            dm=_read_part(f["PartType1"], ndim) if "PartType1" in f else {},
            scene_text=scene_text, scene=scene, code=attrs("Code"), units=units,
            parameters=params, cosmology=cosmology)


def summarise(path: str | os.PathLike) -> str:
    """A human-readable block for ``asph info SNAPSHOT``."""
    s = read_snapshot(path)
    name = s.scene.get("scene.name", "?")
    lines = [f"snapshot   {s.path}",
             f"scene      {name}   ({s.ndim}D, {'periodic' if s.periodic else 'walled'} box "
             f"{' x '.join(f'{b:g}' for b in s.box_size)})",
             f"time       {s.time:.10g}" + (f"   redshift {s.header['Redshift']:.6g}" if s.cosmology else ""),
             f"particles  gas {len(s.gas.get('Masses', []))}   dark matter {len(s.dm.get('Masses', []))}",
             f"physics    {s.code.get('ActivePhysics', '?')}",
             f"code       asph {s.code.get('Version', '?')} (git {s.code.get('GitRevision', '?')}, "
             f"driver {s.code.get('Driver', '?')})"]
    comoving = s.cosmology is not None

    def stats(label: str, arr: np.ndarray) -> str:
        return f"  {label:<16} min {arr.min():< 13.6g} max {arr.max():< 13.6g} mean {arr.mean():< 13.6g}"

    for label, part in (("gas", s.gas), ("dark matter", s.dm)):
        if not part:
            continue
        m = part["Masses"]
        v = part["Velocities"]
        lines.append(f"{label}:")
        for key, text in (("Density", "density"), ("InternalEnergy", "internal energy"),
                          ("SmoothingLength", "smoothing length"), ("Pressure", "pressure")):
            if key in part and len(part[key]):
                lines.append(stats(text, part[key]))
        momentum = (m[:, None] * v).sum(axis=0)
        kinetic = 0.5 * float((m * (v**2).sum(axis=1)).sum())
        lines.append(f"  {'total mass':<16} {m.sum():.10g}")
        lines.append(f"  {'momentum':<16} " + "  ".join(f"{p:.6g}" for p in momentum))
        energy = f"  {'energy':<16} kinetic {kinetic:.10g}"
        if "InternalEnergy" in part:
            thermal = float((m * part["InternalEnergy"]).sum())
            energy += f"   thermal {thermal:.10g}   total {kinetic + thermal:.10g}"
        lines.append(energy + ("   (code variables)" if comoving else ""))
        if "TimeBin" in part and len(part["TimeBin"]):     # timestep = 'bins': the occupied bins
            counts = np.bincount(np.asarray(part["TimeBin"]))
            lines.append(f"  {'time bins':<16} " + "  ".join(f"{k}:{c}" for k, c in enumerate(counts) if c)
                         + "   (bin k: dt_max/2^k)")
    timers = s.timers
    if timers:
        lines.append("timers (s): " + "  ".join(f"{k} {v:.3g}" for k, v in timers.items()))
    return "\n".join(lines)


# ------------------------------------------------------------------------------ physical values
@dataclass
class Physical:
    """A snapshot in physical CGS units, as plain numpy arrays (:func:`read`).

    Every particle array is the stored value times its dataset's ``Conversion factor to
    CGS`` and ``a^(a-scale exponent)``: proper positions (a x in comoving runs), peculiar
    velocities, proper densities, specific energies, temperatures in K.  ``units[name]`` is
    the CGS unit of ``gas[name]`` / ``dm[name]`` (e.g. ``'g cm^-3'``).  In a static box the
    run is dimensionless: every factor is 1 and ``dimensionless`` is true (the units are
    then the scene's own).  Only what the file says is used (its attributes), not the engine.
    """

    path: Path
    ndim: int
    box_size: np.ndarray        #: proper side lengths [cm], ndim values
    periodic: bool
    time: float                 #: cosmic time [s] (static box: t)
    scale_factor: float
    redshift: float
    dimensionless: bool
    gas: dict[str, np.ndarray] = field(default_factory=dict)
    dm: dict[str, np.ndarray] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    cosmology: dict[str, float] | None = None
    #: the 3 proper extents of the stored box (beyond ndim: the file's unit extent)
    box_size3: np.ndarray = field(default_factory=lambda: np.ones(3))

    @property
    def counts(self) -> dict[str, int]:
        return {"gas": len(self.gas.get("Masses", ())), "dm": len(self.dm.get("Masses", ()))}


def _unit_text(exponents: tuple[float, ...]) -> str:
    parts = []
    order = (1, 0, 2, 3, 4)   # g cm s A K
    for name, e in ((("cm", "g", "s", "A", "K")[k], exponents[k]) for k in order):
        if e == 1:
            parts.append(name)
        elif e != 0:
            parts.append(f"{name}^{e:g}")
    return " ".join(parts) or "1"


def read(path: str | os.PathLike) -> Physical:
    """A snapshot or IC file of either writer as physical CGS numpy arrays (:class:`Physical`).

    Positions and velocities keep the stored 3 columns trimmed to ``ndim``; ids are uint64.
    """
    import h5py

    path = Path(path)
    with h5py.File(path, "r") as f:
        if "Header" not in f or "Dimension" not in f["Header"].attrs:
            raise ValueError(f"{path}: no /Header/Dimension; not an asph snapshot")
        hdr = {k: _from_attr(v) for k, v in f["Header"].attrs.items()}
        cosmo = {k: _from_attr(v) for k, v in f["Cosmology"].attrs.items()} if "Cosmology" in f else {}
        comoving = bool(cosmo.get("Cosmological run", 0))
        units = {k: _from_attr(v) for k, v in f["Units"].attrs.items()}
        ndim = int(hdr["Dimension"])
        a = float(hdr.get("Scale-factor", 1.0)) if comoving else 1.0
        length = float(units[SWIFT_UNIT_KEYS["UnitLength_in_cm"]])
        box3 = np.asarray(hdr["BoxSize"], dtype=np.float64) * length * a
        out = Physical(path=path, ndim=ndim, box_size=box3[:ndim].copy(), box_size3=box3,
                       periodic=bool(hdr["Periodic"]),
                       time=float(hdr["Time"]) * float(units[SWIFT_UNIT_KEYS["UnitTime_in_s"]]),
                       scale_factor=a, redshift=float(hdr["Redshift"]),
                       dimensionless=all(float(v) == 1.0 for v in units.values()),
                       cosmology=cosmo if comoving else None)
        aliases = {spec.alias for spec in GAS_FIELDS.values() if spec.alias}
        for part, target in (("PartType0", out.gas), ("PartType1", out.dm)):
            if part not in f:
                continue
            for name, dset in f[part].items():
                if name in aliases:
                    continue
                arr = dset[()]
                if name == "ParticleIDs":
                    target[name] = arr
                    out.units[name] = "1"
                    continue
                if name in ("Coordinates", "Velocities"):
                    arr = arr[:, :ndim]
                at = dset.attrs
                factor = float(np.ravel(at[CGS_KEY])[0]) * a ** float(np.ravel(at["a-scale exponent"])[0])
                target[name] = np.ascontiguousarray(arr, dtype=np.float64) * factor
                out.units[name] = _unit_text(tuple(float(np.ravel(at[k])[0]) for k in UNIT_EXPONENT_KEYS))
    return out
