"""Snapshots and initial-condition files: HDF5 in the layout GADGET-4 and SWIFT write.

One layout for both drivers (docs/snapshot-format.md lists every group, dataset and
attribute): the Python driver writes it here with h5py, the standalone program ``asphpm``
with the HDF5 Fortran API (src/fortran/asph_snapshot.f90), and a test
(tests/unit/test_snapshot.py) checks that the two files agree in groups, datasets,
dtypes, shapes and attributes.

* ``/Header``: GADGET's header attributes (``BoxSize`` always 3 values, ``NumPart_*``
  uint32 as GADGET-2/3 and SWIFT, ``Flag_*`` int32) plus ``Periodic``.
* ``/Units``, ``/Parameters`` (GADGET-4's parameter attributes), ``/Cosmology`` (only in
  cosmological runs), ``/Scene`` (the resolved scene), ``/Code`` (provenance and timers).
* ``/PartType0`` (gas) and ``/PartType1`` (dark matter): float64 datasets, positions and
  velocities always with 3 columns (zeros beyond ``Dimension``), ids uint64; each dataset
  carries SWIFT's unit attributes.

Strings are fixed-length ASCII, null-padded (what h5py writes for ``numpy.bytes_`` and what
the Fortran writer can write too); booleans in ``/Scene`` are h5py's enum bool.
A file is written under ``path + '.tmp'`` and renamed over ``path`` at the very end.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["Snapshot", "write_snapshot", "write_ic", "read_snapshot", "summarise",
           "scene_attributes", "active_physics_text", "GAS_FIELDS", "DM_FIELDS"]

N_TYPES = 6
TMP_SUFFIX = ".tmp"
CGS_KEY = "Conversion factor to CGS (not including cosmological corrections)"
UNIT_EXPONENT_KEYS = ("U_L exponent", "U_M exponent", "U_t exponent", "U_I exponent", "U_T exponent")
UNIT_KEYS = ("UnitLength_in_cm", "UnitMass_in_g", "UnitVelocity_in_cm_per_s", "UnitTime_in_s",
             "UnitCurrent_in_cgs", "UnitTemp_in_cgs")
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
                            required=True),
    "Density": Field("scalar", (-3, 1, 0, 0, 0), -3.0,
                     "SPH density by kernel summation (comoving runs: a^3 times the proper value)"),
    "SmoothingLength": Field("scalar", (1, 0, 0, 0, 0), 1.0,
                             "Smoothing length h of the Gaussian kernel exp(-r^2/h^2), truncated at 3h "
                             "(ASPH: geometric mean of the axes)", required=True),
    "Pressure": Field("scalar", (-1, 1, -2, 0, 0), None,
                      "Pressure (gamma - 1) rho u of the last force evaluation "
                      "(comoving runs: a^(3 gamma) times the proper value)"),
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


def _from_attr(value: Any) -> Any:
    """An attribute as read by h5py, as plain Python (strings decoded, scalars unwrapped)."""
    if isinstance(value, (bytes, np.bytes_)):
        return bytes(value).decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "S":
            return [bytes(s).decode("utf-8", errors="replace") for s in value.ravel()]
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
        if name not in data:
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


def _write_part(f: Any, group: str, arrays: Mapping[str, np.ndarray], table: Mapping[str, Field],
                u: Mapping[str, float], comoving: bool, gamma: float) -> None:
    g = f.create_group(group)
    for name, arr in arrays.items():
        spec = table[name]
        d = g.create_dataset(name, data=arr)
        a_exp = 0.0
        if comoving:
            a_exp = -3.0 * gamma if spec.a_exp is None else spec.a_exp
        _set(d, "a-scale exponent", float(a_exp))
        _set(d, "h-scale exponent", 0.0)
        _set(d, CGS_KEY, _cgs_factor(spec.dims, u))
        for key, e in zip(UNIT_EXPONENT_KEYS, spec.dims):
            _set(d, key, float(e))
        _set(d, "Description", spec.description)


def write_snapshot(path: str | os.PathLike, *, ndim: int, box_size: Any, periodic: bool, time: float,
                   redshift: float | None = None, gas: Mapping[str, Any] | None = None,
                   dm: Mapping[str, Any] | None = None, scene_text: str = "",
                   scene_attrs: Mapping[str, Any] | None = None, code: Mapping[str, Any] | None = None,
                   units: Mapping[str, float] | None = None,
                   cosmology: Mapping[str, float] | None = None) -> Path:
    """Write one snapshot (or IC file) with h5py; returns the path written.

    ``gas`` / ``dm`` map dataset names (:data:`GAS_FIELDS`, :data:`DM_FIELDS`) to arrays,
    one row per particle; positions and velocities (n, ndim).  ``time`` is the time of the
    state (the scale factor in comoving runs).  ``scene_attrs`` ``None``: derived from
    ``scene_text`` by :func:`scene_attributes`.  ``code``: ``Version``, ``GitRevision``,
    ``ActivePhysics``, ``Driver`` (defaults: the package version, 'unknown', the scene's
    physics, 'python'), timers as ``Timer_<phase>`` keys or a ``timers`` mapping, and any
    further key written as it is.  ``units``: the ``Unit*`` values of /Units (default 1.0,
    a dimensionless run).  ``cosmology``: ``Omega0``, ``OmegaLambda``, ``HubbleParam``
    (required), ``OmegaBaryon``, ``Hubble`` (H0 in code units; default 0); None: a static box.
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

    tmp = Path(str(path) + TMP_SUFFIX)
    try:
        with h5py.File(tmp, "w") as f:
            h = f.create_group("Header")
            _set(h, "BoxSize", box3, np.float64)
            _set(h, "Time", float(time), np.float64)
            _set(h, "Redshift", float(redshift), np.float64)
            _set(h, "NumPart_ThisFile", counts, np.uint32)
            _set(h, "NumPart_Total", counts % 2**32, np.uint32)
            _set(h, "NumPart_Total_HighWord", counts // 2**32, np.uint32)
            _set(h, "MassTable", np.zeros(N_TYPES), np.float64)
            _set(h, "NumFilesPerSnapshot", 1, np.int32)
            _set(h, "Dimension", ndim, np.int32)
            for flag in ("Flag_Entropy_ICs", "Flag_Cooling", "Flag_Sfr", "Flag_Feedback"):
                _set(h, flag, 0, np.int32)
            _set(h, "Flag_DoublePrecision", 1, np.int32)
            _set(h, "Omega0", cosmo.get("Omega0", 0.0), np.float64)
            _set(h, "OmegaLambda", cosmo.get("OmegaLambda", 0.0), np.float64)
            _set(h, "HubbleParam", cosmo.get("HubbleParam", 1.0), np.float64)
            _set(h, "Periodic", int(bool(periodic)), np.int32)

            g = f.create_group("Units")
            for key in UNIT_KEYS:
                _set(g, key, u[key], np.float64)

            g = f.create_group("Parameters")
            _set(g, "ComovingIntegrationOn", int(comoving), np.int32)
            _set(g, "Omega0", cosmo.get("Omega0", 0.0), np.float64)
            _set(g, "OmegaLambda", cosmo.get("OmegaLambda", 0.0), np.float64)
            _set(g, "OmegaBaryon", cosmo.get("OmegaBaryon", 0.0), np.float64)
            _set(g, "HubbleParam", cosmo.get("HubbleParam", 1.0), np.float64)
            _set(g, "Hubble", cosmo.get("Hubble", 0.0), np.float64)
            for key in UNIT_KEYS[:3]:
                _set(g, key, u[key], np.float64)

            if comoving:
                g = f.create_group("Cosmology")
                _set(g, "Cosmological run", 1, np.int32)
                _set(g, "Omega_m", cosmo["Omega0"], np.float64)
                _set(g, "Omega_lambda", cosmo["OmegaLambda"], np.float64)
                _set(g, "Omega_b", cosmo["OmegaBaryon"], np.float64)
                _set(g, "h", cosmo["HubbleParam"], np.float64)
                _set(g, "H0 [internal units]", cosmo["Hubble"], np.float64)
                _set(g, "Scale-factor", float(time), np.float64)
                _set(g, "Redshift", float(redshift), np.float64)
                for key, value in cosmo.items():
                    if key not in ("Omega0", "OmegaLambda", "OmegaBaryon", "HubbleParam", "Hubble"):
                        _set(g, key, value)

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
        return float(self.header["Time"])

    @property
    def box_size(self) -> np.ndarray:
        return np.asarray(self.header["BoxSize"], dtype=np.float64)[: self.ndim]

    @property
    def periodic(self) -> bool:
        return bool(self.header["Periodic"])

    @property
    def timers(self) -> dict[str, float]:
        return {k[len("Timer_"):]: float(v) for k, v in self.code.items() if k.startswith("Timer_")}


def _read_part(group: Any, ndim: int) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name, dset in group.items():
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
        scene = attrs("Scene")
        scene_text = scene.pop("namelist", "")
        return Snapshot(
            path=path, header=header,
            gas=_read_part(f["PartType0"], ndim) if "PartType0" in f else {},
            dm=_read_part(f["PartType1"], ndim) if "PartType1" in f else {},
            scene_text=scene_text, scene=scene, code=attrs("Code"), units=attrs("Units"),
            parameters=attrs("Parameters"), cosmology=attrs("Cosmology") if "Cosmology" in f else None)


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
