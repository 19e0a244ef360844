"""Scenes: Fortran namelist files that name a run's physics, initial conditions and output.

A scene is read with f90nml, every group and key is checked against :data:`SCHEMA` (an
unknown one is an error that names the nearest valid key), defaults are filled in, and
the *resolved* scene (every key with its value) is written for the engine, which reads it
with the same Fortran reader the standalone program ``asphpm`` uses.  Value ranges of the
engine's groups are checked by that Fortran reader (one place); this module checks names,
types, choices and the groups only the Python driver reads.
"""
from __future__ import annotations

import contextlib
import copy
import difflib
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import f90nml

from . import SceneError


@dataclass(frozen=True)
class Key:
    """One scene key: its type, default and meaning (the README's scene reference)."""

    kind: str  # 'int' | 'float' | 'str' | 'bool' | 'floats' (list of floats)
    default: Any
    doc: str
    choices: tuple[str, ...] = ()
    length: int = 0  # 'floats': at most this many values (0: any number up to 256)
    engine: bool = True  # read by the Fortran engine (else only by the Python driver)


#: Every group and key a scene may contain.  Defaults equal the Fortran modules'
#: defaults (a test asserts it through the engine's resolved-scene writer).
SCHEMA: dict[str, dict[str, Key]] = {
    "scene": {
        "name": Key("str", "unnamed", "name of the run; the default output directory is out/<name>"),
        "ndim": Key("int", 1, "number of space dimensions: 1, 2 or 3"),
        "ic": Key("str", "shocktube", "initial-condition generator: 'shocktube' (&shocktube), 'zeldovich' "
                  "(plane-wave pancake, &zeldovich), 'linear_mode' (small single mode, &linear_mode), 'noh' "
                  "(Noh's implosion, &noh), 'sedov' (point explosion in cold uniform gas, 2D/3D, &sedov), "
                  "'gaussian_field' (Gaussian random field, the HDM universe of PHYSICS.md §7, &gaussian_field), "
                  "'file' (your own HDF5 file: asph, SWIFT or GADGET-4 layout, &ic_file)",
                  choices=("shocktube", "zeldovich", "linear_mode", "noh", "sedov", "gaussian_field", "file")),
        "ic_file": Key("str", "ic.h5", "IC file inside the output directory (written by `asph ic`, read by asphpm)"),
    },
    "box": {
        "size": Key("floats", [1.0, 1.0, 1.0], "side lengths of the box [0, size(d)) per dimension", length=3),
        "periodic": Key("bool", True, ".true.: periodic box; .false.: reflecting walls at 0 and size(d)"),
    },
    "physics": {
        "hydro": Key("str", "sph", "gas dynamics: 'sph' (isotropic Gaussian kernel, scalar h), "
                     "'asph' (anisotropic kernel, tensor H evolved with the flow, &asph), 'none'",
                     choices=("sph", "asph", "none")),
        "viscosity": Key("str", "monaghan", "artificial viscosity: 'monaghan' (always on for approaching pairs), "
                         "'shock_tracking' (Paper I: on only where a kernel is about to invert), 'none'",
                         choices=("monaghan", "shock_tracking", "none")),
        "gravity": Key("str", "none", "self-gravity of gas and dark matter: 'pm' (periodic particle-mesh, "
                       "&pm; needs a periodic cubic box), 'sheets' (1D only: exact periodic sheet gravity, "
                       "PHYSICS.md §6.2), 'none'", choices=("pm", "sheets", "none")),
        "expansion": Key("str", "none", "background: 'eds' (Einstein-de Sitter, comoving code units of "
                         "PHYSICS.md §1.6: box size 1, H0 = 1; &time t_end, outputs, a_start are scale "
                         "factors; &cosmology), 'none' (static box)", choices=("eds", "none")),
        "dark_matter": Key("bool", False, "collisionless dark-matter particles (PartType1); with hydro = 'none' "
                           "a dark-matter-only run"),
    },
    "hydro": {
        "gamma": Key("float", 5.0 / 3.0, "adiabatic index of the ideal gas"),
    },
    "smoothing": {
        "h_factor": Key("float", 1.2, "h = h_factor (m/rho)^(1/D): smoothing length in units of the local "
                        "spacing, in [0.9, 4] (below 0.9 the Gaussian kernel has too few neighbours; "
                        "docs/stability.md)"),
        "h_rule": Key("str", "density", "'density' (h ∝ rho^(-1/D)) or 'pseudo3d' (1D only, h ∝ rho^(-1/3))",
                      choices=("density", "pseudo3d")),
    },
    "asph": {
        "aspect_max": Key("float", 1000.0, "largest ratio of the longest to the shortest principal smoothing length"),
        "h_min": Key("float", 0.0, "smallest principal smoothing length (0: 1e-5 of the largest box side)"),
        "h_max": Key("float", 0.0, "largest principal smoothing length (0: the smallest box side / 8)"),
        "tensor_coeff": Key("float", 0.2, "C_H of the timestep dt <= C_H / max |eigenvalue of sym(dv/dx)|"),
        "ideal_h_weight": Key("float", 0.0, "omega of the ideal-H relaxation per step (PHYSICS.md §3.4); 0: off"),
        "ideal_h_power": Key("float", 0.25, "p of the ideal-H correction (D psi)^p"),
    },
    "viscosity": {
        "alpha": Key("float", 1.0, "Monaghan viscosity, linear coefficient"),
        "beta": Key("float", 2.0, "Monaghan viscosity, quadratic coefficient"),
        "eps2": Key("float", 0.01, "eps^2 in mu = h v.x/(r^2 + eps^2 h^2) (ASPH: v.eta/(|eta|^2 + eps^2))"),
        "balsara": Key("bool", False, "multiply the viscosity by the Balsara shear limiter (mean of i and j)"),
        "switch_horizon": Key("float", 0.1, "shock tracking: on if the kernel would invert within "
                              "switch_horizon x t_ref (t_ref: the Hubble time with expansion, else switch_time)"),
        "switch_time": Key("float", 0.0, "shock tracking without expansion: t_ref (0: 10 t_end, so that the "
                           "horizon is the run's duration at the default switch_horizon)"),
        "switch_hold": Key("int", 5, "shock tracking: steps the switch stays on after it last fired"),
        "switch_sound": Key("float", 0.0, "shock tracking's pair safety net: a converging pair that would "
                            "meet within switch_sound x its kernel's sound-crossing time h/c (at most the "
                            "horizon; ASPH: the shortest axis) fires the switch, besides one that would within "
                            "a step; 0: within a step only (Paper I)"),
        "heating": Key("str", "switched", "shock tracking: a viscous pair's heat goes to the particle(s) whose "
                       "switch is on ('switched': no heating ahead of the shock), or half to each ('shared')",
                       choices=("switched", "shared")),
    },
    "neighbours": {
        "skin": Key("float", 0.2, "pair lists are built with radius 3h (1 + skin) and reused while still complete"),
        "max_reuse": Key("int", 50, "rebuild the pair list at the latest after this many reuses"),
    },
    "time": {
        "t_end": Key("float", 1.0, "end of the run: the time t, or with expansion = 'eds' the scale factor a"),
        "outputs": Key("floats", [], "snapshot times (scale factors with expansion = 'eds'), increasing, in "
                       "[0, t_end] ([a_start, t_end] with expansion); empty: t_end only"),
        "cfl": Key("float", 0.3, "Courant number of dt = cfl h / (c + 1.2 (alpha c + beta mu_max))"),
        "force_coeff": Key("float", 0.25, "C_f of the force criterion dt = C_f sqrt(h/|a|)"),
        "max_steps": Key("int", 10_000_000, "the run stops with an error after this many steps"),
        "dt_min_fraction": Key("float", 1e-6, "the run stops (exit 3, a crash dump) when a step falls below "
                               "this fraction of the output interval being integrated (a collapsing "
                               "timestep; with timestep = 'bins' a particle's own step); 0: no floor"),
        "slow_factor": Key("float", 100.0, "a warning (in the log and the snapshots' /Code Warnings) when the "
                           "steps to t_end projected from the last 16 steps exceed this many times what the "
                           "first 16 steps projected (a timestep that keeps shrinking; projections under "
                           "1000 steps never warn); 0: no such warning"),
        "a_start": Key("float", 0.0, "expansion = 'eds' only (required there): the scale factor of the initial "
                       "conditions; snapshots' Time is a, Redshift 1/a - 1"),
        "timestep": Key("str", "global", "'global': one step for every particle (the smallest of all criteria); "
                        "'bins': each particle on its own power-of-two time bin dt_max/2^k (docs/timebins.md)",
                        choices=("global", "bins")),
        "max_bins": Key("int", 30, "timestep = 'bins': the deepest bin k (steps down to dt_max/2^max_bins); "
                        "a particle needing a shorter step stops the run with an error"),
        "dt_max": Key("float", 0.0, "timestep = 'bins': the longest step (in t, or in tau with expansion); "
                      "0: the interval to the next output"),
        "bin_limiter": Key("bool", True, "timestep = 'bins': no gas bin more than 2 coarser than a kernel "
                           "neighbour's, and inactive particles woken by a neighbour 2+ bins finer (Saitoh & "
                           "Makino 2009); .false. only to show what goes wrong without it"),
        "long_range": Key("str", "step", "timestep = 'bins' with gravity: 'step': the long-range force (PM or "
                          "sheets) solved and kicked on its own step, the finest of every particle's gravity "
                          "criterion C_f sqrt(Delta_PM/(a|g|)) and the expansion's, with no gas bin coarser "
                          "(GADGET-2's split, docs/timebins.md); 'tick': solved at every tick that has an "
                          "active particle, each particle kicked with it on its own step",
                          choices=("step", "tick")),
    },
    "pm": {
        "n_mesh": Key("int", 64, "gravity = 'pm': mesh points per dimension (discrete Green's function; "
                      "docs/pm-gravity.md)"),
        "gradient_order": Key("int", 4, "finite-difference gradient of the mesh potential: 4 or 2 points"),
        "assignment": Key("str", "cic", "mass assignment and force interpolation (the same kernel both ways): "
                          "'cic' (cloud in cell) or 'tsc' (triangular-shaped cloud, 3 points per dimension; "
                          "less grid-scale aliasing)", choices=("cic", "tsc")),
    },
    "cosmology": {
        "box_mpc": Key("float", 10.0, "expansion = 'eds': the comoving box side L in Mpc (physical units only: "
                       "the code length unit is L)"),
        "hubble_h": Key("float", 0.5, "h of H0 = 100 h km/s/Mpc (physical units only: the code time unit is 1/H0)"),
        "omega_b": Key("float", 0.0, "gas share of Omega_0 = 1 (the gas mass fraction of the initial conditions)"),
        "omega_dm": Key("float", 1.0, "dark-matter share of Omega_0 = 1; omega_b + omega_dm = 1"),
        "dlna_max": Key("float", 0.02, "expansion criterion of the timestep, Delta ln a <= dlna_max (§1.5)"),
    },
    "output": {
        "snapshot_prefix": Key("str", "snap", "snapshots are <out>/<prefix>_NNN.h5"),
        "figure": Key("bool", True, "draw the scene's figure (PNG) at the end of `asph run`"),
        "checkpoint_every": Key("float", 0.0, "write a checkpoint (<out>/<prefix>_checkpoint.h5, the previous "
                                "one kept as <prefix>_checkpoint_prev.h5) every so many wall-clock seconds; 0: never; "
                                "`--restart` continues from it (docs/restart.md)"),
        "checkpoint_steps": Key("int", 0, "write a checkpoint every so many steps; 0: never (docs/restart.md)"),
        "checkpoint_at_outputs": Key("bool", False, "write a checkpoint after every snapshot (docs/restart.md)"),
    },
    "ic_file": {
        "path": Key("str", "", "ic = 'file': the HDF5 initial-condition file (relative paths from the scene "
                    "file's directory): a snapshot or IC file of asph (`asph ic`), or a SWIFT or GADGET-4 IC "
                    "file (docs/snapshot-format.md)", engine=False),
    },
    "shocktube": {
        "x0": Key("float", 0.5, "position of the interface along x", engine=False),
        "rho_l": Key("float", 1.0, "density left of x0", engine=False),
        "p_l": Key("float", 1.0, "pressure left of x0", engine=False),
        "v_l": Key("float", 0.0, "velocity (along x) left of x0", engine=False),
        "rho_r": Key("float", 0.125, "density right of x0", engine=False),
        "p_r": Key("float", 0.1, "pressure right of x0", engine=False),
        "v_r": Key("float", 0.0, "velocity (along x) right of x0", engine=False),
        "n_left": Key("int", 800, "lattice = 'blocks': lattice columns along x in [0, x0) (the right state gets "
                      "the number of columns that makes equal-mass particles give rho_r)", engine=False),
        "lattice": Key("str", "blocks", "'blocks': a near-cubic lattice per state, normal along x; 'displaced': "
                       "one uniform lattice displaced along the normal so that equal masses give both "
                       "densities (any periodic normal)", choices=("blocks", "displaced"), engine=False),
        "normal": Key("floats", [1.0, 0.0, 0.0], "lattice = 'displaced': the tube's normal as integer "
                      "multiples of 2 pi / L_d, e.g. 1, 1 for the diagonal of a square box; the tube's "
                      "length is 1/|k| with k_d = normal_d / L_d", length=3, engine=False),
        "n_lattice": Key("int", 64, "lattice = 'displaced': undisplaced lattice sites per unit length", engine=False),
    },
    "sedov": {
        "n_side": Key("int", 64, "lattice particles per side of the cubic (square) box", engine=False),
        "rho0": Key("float", 1.0, "density of the uniform background", engine=False),
        "energy": Key("float", 1.0, "the blast energy E (exact: the total energy less the background's)",
                      engine=False),
        "u_background": Key("float", 1e-6, "specific internal energy of the cold background", engine=False),
        "r_inject": Key("float", 2.0, "the blast energy goes to the particles within r_inject lattice spacings "
                        "of the box centre, Gaussian-weighted", engine=False),
    },
    "zeldovich": {
        "a_c": Key("float", 1.0 / 7.0, "scale factor of the caustic (shell crossing on the central plane)",
                   engine=False),
        "wavevector": Key("floats", [1.0, 0.0, 0.0], "integer components n of k = 2 pi n / L (first ndim used), "
                          "e.g. 1, 1 for the 45-degree 2D pancake", length=3, engine=False),
        "centre": Key("floats", [0.5, 0.5, 0.5], "a point q_c on the central plane (shift it off the lattice's "
                      "symmetry lines, PHYSICS.md §5.5)", length=3, engine=False),
        "n_side": Key("int", 64, "lattice particles per dimension (gas and dark matter on the same lattice)",
                      engine=False),
        "u_start": Key("float", 1e-8, "cold gas: u~ = u_start (rho/rho_bar)^(2/3) (PHYSICS.md §5.3)",
                       engine=False),
        "lattice": Key("str", "cubic", "unperturbed positions: 'cubic' (the lattice (j + 1/2)/n_side) or 'glass' "
                       "(2D/3D: n_side^D points relaxed from a seeded random start, no lattice rows; "
                       "asph.ic.cosmological.glass)", choices=("cubic", "glass"), engine=False),
    },
    "linear_mode": {
        "amplitude": Key("float", 1e-3, "density contrast b = a_start/a_c of the single Zel'dovich mode at a_start",
                         engine=False),
        "wavevector": Key("floats", [1.0, 0.0, 0.0], "integer components n of k = 2 pi n / L (first ndim used)",
                          length=3, engine=False),
        "phase": Key("float", 0.0, "phase of the mode: delta = amplitude cos(k.q + phase)", engine=False),
        "n_side": Key("int", 32, "lattice particles per dimension", engine=False),
        "u_start": Key("float", 1e-8, "cold gas: u~ = u_start (rho/rho_bar)^(2/3)", engine=False),
    },
    "noh": {
        "geometry": Key("str", "planar", "'planar' (flow along -x toward a plane) or 'radial' (toward a point: "
                        "cylindrical in 2D, spherical in 3D)", choices=("planar", "radial"), engine=False),
        "n_side": Key("int", 64, "lattice particles per unit length along every axis", engine=False),
        "v_in": Key("float", 1.0, "inflow speed", engine=False),
        "rho0": Key("float", 1.0, "initial density", engine=False),
        "u0": Key("float", 1e-6, "initial specific internal energy (cold: Mach v_in / sqrt(gamma (gamma-1) u0))",
                  engine=False),
        "centre": Key("floats", [0.5, 0.5, 0.5], "periodic box: the point (radial) or plane x = centre(1) "
                      "(planar) the gas converges on; with reflecting walls the gas flows into the wall x = 0 "
                      "or the corner at the origin instead", length=3, engine=False),
    },
    "gaussian_field": {
        "spectrum": Key("str", "hdm", "'hdm': Delta^2(k) ∝ (k/k_D)^(3+index) 10^(-2 (k/k_D)^1.5) (PHYSICS.md §7.2); "
                        "'power_law': no damping (tests)", choices=("hdm", "power_law"), engine=False),
        "index": Key("float", 1.0, "primordial index n: Delta^2 ∝ k^(3+n) (n = 1: Harrison-Zel'dovich; P_2D ∝ "
                     "k^(n+1), P_3D ∝ k^n)", engine=False),
        "damping_mpc": Key("float", 0.0, "spectrum = 'hdm': lambda_D = 2 pi/k_D in Mpc (0: 13 (Omega h^2)^-1 Mpc "
                           "with &cosmology hubble_h)", engine=False),
        "n_min": Key("int", 1, "smallest included |n| (k = 2 pi n / L)", engine=False),
        "n_max": Key("int", 256, "largest included |n| (circular cut; modes at or above the lattice's Nyquist "
                     "n_side/2 are left out)", engine=False),
        "sigma": Key("float", 1.3, "rms density contrast at a = 1 over the included modes (COBE, PHYSICS.md §7.3)",
                     engine=False),
        "normalise": Key("str", "realised", "sigma is that of the 'realised' field (§7.3's recipe) or its "
                         "'expected' value", choices=("realised", "expected"), engine=False),
        "amplitudes": Key("str", "gaussian", "'gaussian' (Rayleigh amplitudes, random phases) or 'fixed' "
                          "(|delta_n| = sqrt(P), random phases only; §7.4)", choices=("gaussian", "fixed"),
                          engine=False),
        "seed": Key("int", 1, "random seed (numpy PCG64; the same field on any rank count and at any n_side)",
                    engine=False),
        "n_side": Key("int", 512, "lattice sites per dimension (the field is made on this lattice)", engine=False),
        "layout": Key("str", "shared", "'shared': one n_side^D lattice, every gas_stride-th site per direction "
                      "gas, the rest dark matter, equal masses (omega_b = gas_stride^-D); 'separate': n_side^D "
                      "dark matter and (n_side/gas_stride)^D gas on their own lattices",
                      choices=("shared", "separate"), engine=False),
        "gas_stride": Key("int", 4, "gas lattice spacing in DM lattice spacings", engine=False),
        "temperature_k": Key("float", 100.0, "initial gas temperature at a_start in K (mu = 1; isentropic: "
                             "u~ ∝ rho^(2/3))", engine=False),
    },
}

#: Groups that exist only for one initial-condition generator.
IC_GROUPS = {"shocktube": "shocktube", "zeldovich": "zeldovich", "linear_mode": "linear_mode", "noh": "noh",
             "sedov": "sedov",
             "gaussian_field": "gaussian_field", "ic_file": "file"}


def _parse(text: str, what: str) -> Any:
    """f90nml's reading of a namelist text; its errors (some with empty messages, some after
    printing its parser state to stdout) become one SceneError and nothing on stdout."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            return f90nml.reads(text)
    except Exception as exc:  # f90nml raises several types for malformed files
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SceneError(f"{what} ({detail}); a scene is Fortran namelist groups, "
                         "e.g. &scene ndim = 1 /") from None


def _nearest(word: str, candidates: list[str]) -> str:
    close = difflib.get_close_matches(word, candidates, n=1, cutoff=0.5)
    return f" (did you mean '{close[0]}'?)" if close else f" (valid: {', '.join(sorted(candidates))})"


def _convert(group: str, name: str, key: Key, value: Any) -> Any:
    where = f"&{group} {name}"
    if key.kind == "bool":
        if not isinstance(value, bool):
            raise SceneError(f"{where} = {value!r}: expected a logical (.true. or .false.)")
        return value
    if key.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(f"{where} = {value!r}: expected an integer")
        return value
    if key.kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(f"{where} = {value!r}: expected a real number")
        return float(value)
    if key.kind == "str":
        if not isinstance(value, str):
            raise SceneError(f"{where} = {value!r}: expected a quoted string")
        value = value.strip()
        if key.choices:
            value = value.lower()
            if value not in key.choices:
                raise SceneError(f"{where} = '{value}' is not a valid choice{_nearest(value, list(key.choices))}")
        return value
    if key.kind == "floats":
        values = value if isinstance(value, list) else [value]
        values = [v for v in values if v is not None]
        limit = key.length or 256
        if len(values) > limit:
            raise SceneError(f"{where}: at most {limit} values, got {len(values)}")
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise SceneError(f"{where} = {value!r}: expected real numbers")
        values = [float(v) for v in values]
        if key.length:  # a fixed-length array: unspecified trailing entries keep the default
            values = values + list(key.default)[len(values):]
        return values
    if key.kind in ("strs", "ints"):
        values = value if isinstance(value, list) else [value]
        values = [v for v in values if v is not None]
        want = str if key.kind == "strs" else int
        for v in values:
            if isinstance(v, bool) or not isinstance(v, want):
                raise SceneError(f"{where} = {value!r}: expected {'quoted strings' if want is str else 'integers'}")
        if key.kind == "strs":
            values = [v.strip().lower() for v in values]
            for v in values:
                if key.choices and v not in key.choices:
                    raise SceneError(f"{where}: '{v}' is not a valid choice{_nearest(v, list(key.choices))}")
        return values
    raise AssertionError(f"unknown key kind {key.kind}")


def defaults() -> dict[str, dict[str, Any]]:
    """The resolved scene of an empty scene file."""
    return {g: {k: copy.deepcopy(key.default) for k, key in keys.items()} for g, keys in SCHEMA.items()}


@dataclass
class Scene:
    """A checked scene with every default filled in."""

    values: dict[str, dict[str, Any]]
    path: Path | None = None
    given: dict[str, set[str]] = field(default_factory=dict)  # keys the file set

    # -- reading -------------------------------------------------------------------
    @classmethod
    def read(cls, path: str | Path, overrides: list[str] | None = None) -> "Scene":
        """Read and check a scene file; ``overrides`` ('group.key=value') are all applied
        first and the scene is checked once, so that overrides that only make sense
        together (t_end and outputs) are accepted."""
        path = Path(path)
        if not path.is_file():
            raise SceneError(f"scene '{path}' does not exist")
        nml = _parse(path.read_text(errors="replace"), f"scene '{path}' is not a valid namelist file")
        if not nml:
            raise SceneError(f"scene '{path}' has no namelist group (&scene ... /): an empty scene is refused")
        scene = cls.from_namelist(nml, path=path, check=False)
        for item in overrides or []:
            scene = scene.with_override(item, check=False)
        ic_file = scene.values["ic_file"]["path"]
        if ic_file and not Path(ic_file).is_absolute():   # relative to the scene file, kept absolute
            scene.values["ic_file"]["path"] = str((path.parent / ic_file).resolve())
        scene.check()
        return scene

    @classmethod
    def from_text(cls, text: str, path: Path | None = None) -> "Scene":
        return cls.from_namelist(_parse(text, "scene text is not a valid namelist"), path=path)

    @classmethod
    def from_namelist(cls, nml: Mapping[str, Any], path: Path | None = None, check: bool = True) -> "Scene":
        values = defaults()
        given: dict[str, set[str]] = {}
        where = f"scene '{path}'" if path else "scene"
        for group, body in nml.items():
            group = group.lower()
            if group == "study":   # the old way of running a scene as a set
                raise SceneError(f"{where}: &study is a study file's group now: put the methods and sizes in "
                                 "a study file and run `asph study` (docs/study.md, runs/studies/)")
            if group not in SCHEMA:
                raise SceneError(f"{where}: unknown group &{group}{_nearest(group, list(SCHEMA))}")
            if isinstance(body, list):
                raise SceneError(f"{where}: group &{group} appears more than once")
            for name, value in body.items():
                name = name.lower()
                if name not in SCHEMA[group]:
                    raise SceneError(f"{where}: unknown key '{name}' in &{group}"
                                     f"{_nearest(name, list(SCHEMA[group]))}")
                values[group][name] = _convert(group, name, SCHEMA[group][name], value)
                given.setdefault(group, set()).add(name)
        scene = cls(values=values, path=path, given=given)
        if check:
            scene.check()
        return scene

    def with_override(self, item: str, check: bool = True) -> "Scene":
        """A copy with one 'group.key=value' override (value in namelist syntax); checked
        unless ``check`` is false (the caller checks after its last override)."""
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise SceneError(f"override '{item}': expected group.key=value, e.g. time.t_end=0.1")
        lhs, rhs = item.split("=", 1)
        group, name = (s.strip().lower() for s in lhs.split(".", 1))
        if group not in SCHEMA:
            raise SceneError(f"override '{item}': unknown group &{group}{_nearest(group, list(SCHEMA))}")
        if name not in SCHEMA[group]:
            raise SceneError(f"override '{item}': unknown key '{name}' in &{group}"
                             f"{_nearest(name, list(SCHEMA[group]))}")
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # f90nml prints its state on some errors
                parsed = f90nml.reads(f"&{group}\n {name} = {rhs}\n/\n")[group][name]
        except Exception as exc:
            raise SceneError(f"override '{item}': cannot parse the value: {exc}") from None
        values = copy.deepcopy(self.values)
        values[group][name] = _convert(group, name, SCHEMA[group][name], parsed)
        given = copy.deepcopy(self.given)
        given.setdefault(group, set()).add(name)
        scene = Scene(values=values, path=self.path, given=given)
        if check:
            scene.check()
        return scene

    # -- checks of what the engine does not read -----------------------------------
    def check(self) -> None:
        v = self.values
        ndim = v["scene"]["ndim"]
        if ndim not in (1, 2, 3):
            raise SceneError(f"&scene ndim = {ndim} is not 1, 2 or 3")
        ic = v["scene"]["ic"]
        for group, owner in IC_GROUPS.items():
            if group in self.given and owner != ic:
                raise SceneError(f"group &{group} is for ic = '{owner}', but this scene has ic = '{ic}'")
        outputs = v["time"]["outputs"]
        if any(b <= a for a, b in zip(outputs, outputs[1:])):
            raise SceneError("&time outputs must be increasing")
        # with expansion the times are scale factors and the run starts at a_start: an output
        # before it could never be written (the engine refuses it too; asph check must agree)
        comoving = v["physics"]["expansion"] == "eds"
        start, start_name = (v["time"]["a_start"], "a_start") if comoving else (0.0, "0")
        t_end = v["time"]["t_end"]
        if outputs and (outputs[0] < start or outputs[-1] > t_end):
            bad = outputs[0] if outputs[0] < start else outputs[-1]
            raise SceneError(f"&time outputs must lie in [{start_name}, t_end] = [{start:g}, {t_end:g}]; "
                             f"got {bad:g}")
        if ic == "shocktube":
            st = v["shocktube"]
            size = v["box"]["size"][0]
            if not 0.0 < st["x0"] < size:
                raise SceneError(f"&shocktube x0 = {st['x0']} must lie inside the box (0, {size})")
            for k in ("rho_l", "rho_r", "p_l", "p_r"):
                if not st[k] > 0.0:
                    raise SceneError(f"&shocktube {k} = {st[k]} must be positive")
            if st["n_left"] < 1:
                raise SceneError("&shocktube n_left must be >= 1")
        if ic in ("zeldovich", "linear_mode"):
            self._check_plane_wave(ic)
        if ic == "file" and not v["ic_file"]["path"]:
            raise SceneError("ic = 'file' needs &ic_file path = '...' (the HDF5 initial-condition file)")
        if ic == "noh":
            g = v["noh"]
            if g["geometry"] == "radial" and ndim == 1:
                raise SceneError("&noh geometry = 'radial' needs ndim = 2 (cylindrical) or 3 (spherical)")
            if g["n_side"] < 2 or not g["v_in"] > 0.0 or not g["rho0"] > 0.0 or not g["u0"] > 0.0:
                raise SceneError("&noh needs n_side >= 2 and positive v_in, rho0, u0")
            size = v["box"]["size"][:ndim]
            if v["box"]["periodic"] and not all(0.0 < c < s for c, s in zip(g["centre"][:ndim], size)):
                raise SceneError(f"&noh centre = {g['centre'][:ndim]} must lie inside the box {size}")
        if ic == "gaussian_field":
            self._check_gaussian_field()

    def _check_gaussian_field(self) -> None:
        v = self.values
        g = v["gaussian_field"]
        if v["physics"]["expansion"] != "eds":
            raise SceneError("ic = 'gaussian_field' is a cosmological set-up: it needs &physics expansion = 'eds'")
        if any(s != v["box"]["size"][0] for s in v["box"]["size"][: self.ndim]) or not v["box"]["periodic"]:
            raise SceneError("ic = 'gaussian_field' needs a periodic cubic box")
        if g["n_side"] < 4:
            raise SceneError("&gaussian_field n_side must be >= 4")
        if g["gas_stride"] < 1 or g["n_side"] % g["gas_stride"]:
            raise SceneError(f"&gaussian_field gas_stride = {g['gas_stride']} must be >= 1 and divide "
                             f"n_side = {g['n_side']}")
        if not 1 <= g["n_min"] <= g["n_max"]:
            raise SceneError("&gaussian_field needs 1 <= n_min <= n_max")
        if not g["sigma"] > 0.0:
            raise SceneError("&gaussian_field sigma must be positive")
        if not g["temperature_k"] > 0.0:
            raise SceneError("&gaussian_field temperature_k must be positive")
        if g["seed"] < 0:
            raise SceneError("&gaussian_field seed must be >= 0")
        if g["layout"] == "shared" and v["physics"]["hydro"] != "none" and v["physics"]["dark_matter"]:
            want = float(g["gas_stride"]) ** -self.ndim
            if abs(v["cosmology"]["omega_b"] - want) > 1e-12:
                raise SceneError(f"&gaussian_field layout = 'shared' gives every particle the same mass, so "
                                 f"&cosmology omega_b must be gas_stride^-ndim = {want:g} "
                                 f"(got {v['cosmology']['omega_b']:g}); or use layout = 'separate'")

    def _check_plane_wave(self, ic: str) -> None:
        v = self.values
        if v["physics"]["expansion"] != "eds":
            raise SceneError(f"ic = '{ic}' is a cosmological set-up: it needs &physics expansion = 'eds'")
        g = v[ic]
        n = g["wavevector"][: self.ndim]
        if any(c != round(c) for c in n) or not any(n):
            raise SceneError(f"&{ic} wavevector = {n}: the first ndim components must be integers, not all 0")
        if g["n_side"] < 2:
            raise SceneError(f"&{ic} n_side must be >= 2")
        if not g["u_start"] > 0.0:
            raise SceneError(f"&{ic} u_start must be positive")
        a_start = v["time"]["a_start"]
        if ic == "zeldovich":
            if g["lattice"] == "glass" and (self.ndim == 1 or g["n_side"] < 6):
                raise SceneError("&zeldovich lattice = 'glass' needs ndim = 2 or 3 and n_side >= 6 "
                                 f"(ndim = {self.ndim}, n_side = {g['n_side']})")
            if not g["a_c"] > 0.0:
                raise SceneError("&zeldovich a_c must be positive")
            if a_start > 0.0 and not a_start < g["a_c"]:
                raise SceneError(f"&zeldovich a_c = {g['a_c']:g}: the initial conditions (a_start = {a_start:g}) "
                                 "must precede shell crossing")
        elif not 0.0 < g["amplitude"] < 1.0:
            raise SceneError("&linear_mode amplitude must lie in (0, 1)")

    # -- views ---------------------------------------------------------------------
    @property
    def name(self) -> str:
        return str(self.values["scene"]["name"])

    @property
    def ndim(self) -> int:
        return int(self.values["scene"]["ndim"])

    def __getitem__(self, group: str) -> dict[str, Any]:
        return self.values[group]

    @property
    def comoving(self) -> bool:
        """Expansion on: the scene's times are scale factors."""
        return self.values["physics"]["expansion"] == "eds"

    def output_times(self) -> list[float]:
        outs = list(self.values["time"]["outputs"])
        return outs if outs else [float(self.values["time"]["t_end"])]

    def active_physics(self) -> str:
        p = self.values["physics"]
        dm = "yes" if p["dark_matter"] else "no"
        return (f"hydro={p['hydro']} viscosity={p['viscosity']} gravity={p['gravity']} "
                f"expansion={p['expansion']} dark_matter={dm}")

    def to_text(self, engine_only: bool = False) -> str:
        """The resolved scene as namelist text (every key, defaults filled in)."""
        nml = f90nml.Namelist()
        for group, keys in self.values.items():
            if group in IC_GROUPS and IC_GROUPS[group] != self.values["scene"]["ic"]:
                continue
            body = {}
            for name, val in keys.items():
                key = SCHEMA[group][name]
                if engine_only and not key.engine:
                    continue
                if key.kind in ("floats", "strs", "ints") and not val:
                    continue
                body[name] = val
            if body:
                nml[group] = body
        buf = io.StringIO()
        nml.float_format = ".17g"
        nml.write(buf)
        return buf.getvalue()

    def write(self, path: str | Path) -> None:
        Path(path).write_text(self.to_text())


def reference_markdown() -> str:
    """The scene reference (every group and key, default and meaning) as Markdown."""
    lines = []
    for group, keys in SCHEMA.items():
        lines.append(f"**`&{group}`**\n")
        lines.append("| key | type | default | meaning |")
        lines.append("|---|---|---|---|")
        for name, key in keys.items():
            default = key.default
            if key.kind == "bool":
                shown = ".true." if default else ".false."
            elif key.kind == "str":
                shown = f"'{default}'"
            elif key.kind in ("floats", "ints"):
                shown = ", ".join(f"{x:g}" for x in default) or "(none)"
            elif key.kind == "strs":
                shown = ", ".join(f"'{x}'" for x in default) or "(none)"
            elif key.kind == "float":
                shown = f"{default:.10g}"
            else:
                shown = str(default)
            lines.append(f"| `{name}` | {key.kind} | `{shown}` | {key.doc} |")
        lines.append("")
    return "\n".join(lines)

