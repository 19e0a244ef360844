"""`asph study STUDY`: what accuracy costs in time.

A study file (a namelist, runs/studies/*.nml; docs/study.md) names a base scene, the
reference every run is judged against and the scene keys to vary.  Each run goes through
the engine in its own process; the error against the reference, the engine's wall and CPU
time (start-up apart), steps, particle updates, neighbour-list builds and peak memory are
recorded, and the study folder gets a CSV, a Markdown table, the frontier figure (error
against wall time, Pareto front marked) and per-method power-law fits (error ∝ N^-p,
time ∝ N^q) with what each halving of the error costs.  A cache keyed on the resolved scene
and the code version makes a second run of the same study do nothing.
"""
from __future__ import annotations

import csv
import difflib
import hashlib
import io
import itertools
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from . import AsphError, FortranError, SceneError, __version__
from .scene import SCHEMA, Scene


#: Each method as scene overrides (PHYSICS.md §5.4: Paper I's SPH is h ∝ rho^(-1/3) in 1D
#: with viscosity for every approaching pair; its ASPH has h_x ∝ 1/rho and shock tracking).
def method_overrides(method: str, ndim: int) -> list[str]:
    if method == "asph":
        return ["physics.hydro='asph'", "physics.viscosity='shock_tracking'", "smoothing.h_rule='density'"]
    if method == "sph":
        rule = "pseudo3d" if ndim == 1 else "density"
        return ["physics.hydro='sph'", "physics.viscosity='monaghan'", f"smoothing.h_rule='{rule}'"]
    raise ValueError(f"unknown method '{method}'")


#: The IC key that sets the particle number (the default resolution axis of a study).
SIZE_KEYS = {"zeldovich": "zeldovich.n_side", "shocktube": "shocktube.n_left", "linear_mode": "linear_mode.n_side"}

#: The references a study can be judged against, as every output labels them.
REFERENCES = {
    "riemann": "the exact Riemann solution (asph.reference.riemann)",
    "pancake1d": "the 1D pancake reference solver (asph.reference.pancake1d)",
    "pancake2d": "the 1D pancake reference solver folded on the 2D pancake's normal (asph.analysis.pancake2d)",
    "finest": "the finest run of the study (the same code, NOT an independent truth)",
}
#: Error columns per reference (the first is the default `metric`).
METRICS = {
    "riemann": ("L1_rho", "L1_v", "L1_P"),
    "pancake1d": ("l1_logT_shocked", "l1_logrho_shocked", "l1_logT_preshock", "shock_error_h", "preheated"),
    "pancake2d": ("l1_logT_shocked", "l1_logrho_shocked", "shock_error_h", "preheat_max", "preheated"),
    "finest": ("L1_logrho", "L1_logu"),
}
METRIC_NAMES = {"L1_rho": "L1 rho", "L1_v": "L1 v", "L1_P": "L1 P", "l1_logT_shocked": "L1 log T",
                "l1_logrho_shocked": "L1 log rho", "l1_logT_preshock": "L1 log T (pre-shock)",
                "L1_logrho": "L1 log rho", "L1_logu": "L1 log u"}

#: Keys of a study file's groups: (kind, default, meaning) -- docs/study.md lists them.
STUDY_KEYS: dict[str, dict[str, tuple[str, Any, str]]] = {
    "study": {
        "name": ("str", None, "the study's name; its folder defaults to out/studies/<name>"),
        "scene": ("str", None, "the base scene, relative to the study file"),
        "reference": ("str", None, "'riemann', 'pancake1d', 'pancake2d' or 'finest'"),
        "metric": ("str", "", "the error column on the figure and in the fits (default: the reference's first)"),
        "target": ("float", 0.0, "the error the summary sentence asks for (0: the median error of the study)"),
        "combine": ("str", "every", "'every' combination of the &vary values, or 'listed': the i-th values together"),
        "size": ("str", "", "the resolution key (default: the IC's particle-number key, e.g. zeldovich.n_side)"),
        "fit_from": ("int", 0, "fit only runs with size >= fit_from (the resolved points; 0: all)"),
        "set": ("strs", [], "overrides 'group.key=value' applied to every run, before the varied keys"),
    },
    "method": {
        "name": ("str", None, "the method's name, a value of the 'method' key of &vary"),
        "set": ("strs", [], "its overrides 'group.key=value'"),
    },
    "vary": {
        "key": ("str", None, "'method' or any scene key group.key"),
        "values": ("any", None, "its values in namelist syntax (a list-valued key: one quoted string per value)"),
        "with": ("str", "", "another &vary key whose i-th value this key's i-th value goes with (not combined "
                 "separately), e.g. pm.n_mesh with zeldovich.n_side"),
    },
}


def _nearest(word: str, candidates: Sequence[str]) -> str:
    close = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.5)
    return f" (did you mean '{close[0]}'?)" if close else f" (valid: {', '.join(sorted(candidates))})"


# ------------------------------------------------------------------------------ the study file
@dataclass
class Axis:
    key: str                 # 'method' or group.key
    values: list[Any]
    link: str = ""           # 'with': the key whose i-th value this one's i-th goes with


@dataclass
class Member:
    """One run of a study."""

    label: str               # e.g. "asph N=256"
    variant: str             # the line on the figure: every varied value but the size
    size: int | None         # the value of the size key
    values: dict[str, Any]   # every varied key's value
    scene: Scene

    @property
    def scene_hash(self) -> str:
        return hashlib.sha256(self.scene.to_text().encode()).hexdigest()[:16]


@dataclass
class Study:
    name: str
    path: Path
    scene_path: Path
    base: Scene
    reference: str
    metric: str
    target: float
    combine: str
    size_key: str
    fit_from: int
    fixed: list[str]
    methods: dict[str, list[str]]
    axes: list[Axis]
    members: list[Member] = field(default_factory=list)

    @property
    def reference_label(self) -> str:
        if self.reference == "finest":
            return f"the finest run of the study, {self.finest().label} (the same code, NOT an independent truth)"
        return REFERENCES[self.reference]

    def finest(self) -> Member:
        """The reference run of reference = 'finest': the largest size of the first variant."""
        first = self.members[0].variant
        return max((m for m in self.members if m.variant == first), key=lambda m: m.size or 0)


def _namelist_value(kind: str, value: Any) -> str:
    """A study value as namelist text for Scene.with_override."""
    if isinstance(value, bool):
        return ".true." if value else ".false."
    if isinstance(value, str):
        return value if kind in ("floats", "strs", "ints") else "'" + value.replace("'", "''") + "'"
    return repr(value)


def _short(key: str) -> str:
    return key.split(".", 1)[-1]


def read_study(path: str | Path, overrides: Sequence[str] = ()) -> Study:
    """Read and check a study file, and build (and check) every run's scene; nothing runs.
    `overrides` ('group.key=value') apply to every run after the file's &study set."""
    import f90nml
    path = Path(path)
    where = f"study '{path}'"
    if not path.is_file():
        raise SceneError(f"study '{path}' does not exist")
    try:
        nml = f90nml.read(str(path))
    except Exception as exc:  # f90nml raises several types for malformed files
        raise SceneError(f"{where} is not a valid namelist file: {exc}") from None
    groups: dict[str, list[dict[str, Any]]] = {}
    for group, body in nml.items():
        group = group.lower()
        if group not in STUDY_KEYS:
            raise SceneError(f"{where}: unknown group &{group}{_nearest(group, STUDY_KEYS)}")
        for entry in body if isinstance(body, list) else [body]:
            values = {}
            for name, value in entry.items():
                name = name.lower()
                if name not in STUDY_KEYS[group]:
                    raise SceneError(f"{where}: unknown key '{name}' in &{group}{_nearest(name, STUDY_KEYS[group])}")
                values[name] = value
            for name, (kind, default, _) in STUDY_KEYS[group].items():
                if name not in values:
                    if default is None:
                        raise SceneError(f"{where}: &{group} needs '{name}'")
                    values[name] = default
                values[name] = _study_value(where, group, name, kind, values[name])
            groups.setdefault(group, []).append(values)
    if len(groups.get("study", [])) != 1:
        raise SceneError(f"{where}: needs exactly one &study group")
    if not groups.get("vary"):
        raise SceneError(f"{where}: needs at least one &vary group (key = 'group.key', values = ...)")
    s = groups["study"][0]
    if not all(c.isalnum() or c in "_.-" for c in s["name"]):
        raise SceneError(f"{where}: &study name = '{s['name']}': letters, digits, '_', '.' and '-' only "
                         "(it names the study's folder)")
    reference = s["reference"].lower()
    if reference not in REFERENCES:
        raise SceneError(f"{where}: &study reference = '{reference}' is not one of{_nearest(reference, REFERENCES)}")
    scene_path = (path.parent / s["scene"]).resolve()
    try:
        base = Scene.read(scene_path)
    except SceneError as exc:
        raise SceneError(f"{where}: base scene: {exc}") from None
    metric = s["metric"] or METRICS[reference][0]
    if metric not in METRICS[reference]:
        raise SceneError(f"{where}: &study metric = '{metric}' is not an error of reference = '{reference}'"
                         f"{_nearest(metric, METRICS[reference])}")
    combine = s["combine"].lower()
    if combine not in ("every", "listed"):
        raise SceneError(f"{where}: &study combine = '{combine}' must be 'every' or 'listed'")
    methods = {m["name"].lower(): m["set"] for m in groups.get("method", [])}
    axes = []
    for v in groups["vary"]:
        key = v["key"].strip().lower()
        if key != "method":
            if "." not in key:
                raise SceneError(f"{where}: &vary key = '{key}': expected 'method' or group.key, e.g. zeldovich.n_side")
            group, name = key.split(".", 1)
            if group not in SCHEMA:
                raise SceneError(f"{where}: &vary key = '{key}': unknown group &{group}{_nearest(group, SCHEMA)}")
            if name not in SCHEMA[group]:
                raise SceneError(f"{where}: &vary key = '{key}': unknown key '{name}' in &{group}"
                                 f"{_nearest(name, SCHEMA[group])}")
        values = v["values"] if isinstance(v["values"], list) else [v["values"]]
        values = [x for x in values if x is not None]
        if not values:
            raise SceneError(f"{where}: &vary key = '{key}' has no values")
        if key == "method":
            values = [str(x).lower() for x in values]
            for m in values:
                if m not in methods and m not in ("asph", "sph"):
                    raise SceneError(f"{where}: method '{m}' is neither built in ('asph', 'sph') nor a &method group")
        if any(a.key == key for a in axes):
            raise SceneError(f"{where}: &vary key = '{key}' appears twice")
        axes.append(Axis(key=key, values=values, link=v["with"].strip().lower()))
    keys = {a.key: a for a in axes}
    for a in axes:
        if a.link:
            target = keys.get(a.link)
            if target is None or target.link:
                raise SceneError(f"{where}: &vary key = '{a.key}' with = '{a.link}': that must be another, "
                                 "unlinked &vary key")
            if len(a.values) != len(target.values):
                raise SceneError(f"{where}: &vary key = '{a.key}' has {len(a.values)} values, '{a.link}' "
                                 f"{len(target.values)}: with = pairs them one to one")
    size_key = s["size"].lower() or SIZE_KEYS.get(base["scene"]["ic"], "")
    if combine == "listed" and len({len(a.values) for a in axes if not a.link}) > 1:
        raise SceneError(f"{where}: combine = 'listed' needs the same number of values in every &vary "
                         f"(got {', '.join(f'{a.key}: {len(a.values)}' for a in axes)})")
    study = Study(name=s["name"], path=path, scene_path=scene_path, base=base, reference=reference, metric=metric,
                  target=s["target"], combine=combine, size_key=size_key, fit_from=s["fit_from"],
                  fixed=list(s["set"]) + list(overrides),
                  methods=methods, axes=axes)
    study.members = _members(study, where)
    check_reference(study, where)
    return study


def _study_value(where: str, group: str, name: str, kind: str, value: Any) -> Any:
    bad = f"{where}: &{group} {name} = {value!r}"
    if kind == "str":
        if not isinstance(value, str) or (not value.strip() and STUDY_KEYS[group][name][1] is None):
            raise SceneError(f"{bad}: expected a quoted string")
        return value.strip()
    if kind == "strs":
        values = [v for v in (value if isinstance(value, list) else [value]) if v is not None]
        if not all(isinstance(v, str) for v in values):
            raise SceneError(f"{bad}: expected quoted strings")
        return [v.strip() for v in values]
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(f"{bad}: expected a real number")
        return float(value)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise SceneError(f"{bad}: expected an integer")
        return value
    return value


def _members(study: Study, where: str) -> list[Member]:
    axes = [a for a in study.axes if not a.link]
    linked = [a for a in study.axes if a.link]
    combos = (list(itertools.product(*(a.values for a in axes))) if study.combine == "every"
              else list(zip(*(a.values for a in axes))))
    by_key = {a.key: a for a in axes}
    base = study.base
    try:
        for item in study.fixed:
            base = base.with_override(item, check=False)
        base.check()  # once, after every override (one alone may be inconsistent)
    except SceneError as exc:
        raise SceneError(f"{where}: &study set: {exc}") from None
    members = []
    for combo in combos:
        values = dict(zip((a.key for a in axes), combo))
        for a in linked:
            values[a.key] = a.values[by_key[a.link].values.index(values[a.link])]
        scene = base
        overrides = []
        if "method" in values:
            m = values["method"]
            overrides += study.methods.get(m) or method_overrides(m, base.ndim)
        for key, value in values.items():
            if key != "method":
                group, name = key.split(".", 1)
                overrides.append(f"{key}={_namelist_value(SCHEMA[group][name].kind, value)}")
        try:
            for item in overrides:
                scene = scene.with_override(item, check=False)
            scene.check()
        except SceneError as exc:
            raise SceneError(f"{where}: run {values}: {exc}") from None
        size = values.get(study.size_key)
        if size is None and study.size_key:
            group, name = study.size_key.split(".", 1)
            size = scene[group][name] if group in SCHEMA and name in SCHEMA[group] else None
        with_size = {study.size_key} | {a.key for a in linked if a.link == study.size_key}
        variant = ", ".join(str(v) if k == "method" else f"{_short(k)}={v}"
                            for k, v in values.items() if k not in with_size) or study.name
        label = variant + (f" N={size}" if study.size_key in values else "")
        members.append(Member(label=label, variant=variant, size=size, values=values, scene=scene))
    labels = [m.label for m in members]
    dup = {x for x in labels if labels.count(x) > 1}
    if dup:
        raise SceneError(f"{where}: runs with the same values: {', '.join(sorted(dup))}")
    return members


# ------------------------------------------------------------------------------ references
#: Paper I's 1D pancake (PHYSICS.md §5.1), which the reference solver integrates.
PAPER_PANCAKE = {"omega_b": 0.5, "omega_dm": 0.5, "a_c": 1.0 / 7.0, "a_start": 1.0 / 28.0}


def _pancake_misfit(scene: Scene, ndim: int) -> str | None:
    """Why the pancake reference does not describe this scene (None: it does)."""
    if scene.ndim != ndim:
        return f"ndim = {scene.ndim}, the reference needs {ndim}"
    if scene["scene"]["ic"] != "zeldovich":
        return f"ic = '{scene['scene']['ic']}', the reference needs 'zeldovich'"
    if scene["physics"]["hydro"] == "none":
        return "hydro = 'none': there is no gas to compare"
    z, c = scene["zeldovich"], scene["cosmology"]
    got = {"omega_b": c["omega_b"], "omega_dm": c["omega_dm"], "a_c": z["a_c"], "a_start": scene["time"]["a_start"]}
    for k, v in PAPER_PANCAKE.items():
        if abs(got[k] - v) > 1e-9 * abs(v):
            return f"{k} = {got[k]:g}, the reference solves Paper I's {v:g}"
    if any(s != 1.0 for s in scene["box"]["size"][:ndim]):
        return "the box is not the unit box"
    n = np.asarray(z["wavevector"][:ndim], dtype=float)
    lam = 1.0 / float(np.linalg.norm(n))
    if abs(z["u_start"] - 1e-8 * lam**2) > 1e-6 * 1e-8 * lam**2:
        return (f"u_start = {z['u_start']:g}: the reference starts at 1e-8 (H0 lambda_p)^2 = {1e-8 * lam**2:g} "
                "in this scene's units")
    return None


def check_reference(study: Study, where: str) -> None:
    """Does the reference describe every run's scene?  An error names the first that does not."""
    ref = study.reference
    for m in study.members:
        s = m.scene
        why = None
        if ref == "riemann" and s["scene"]["ic"] != "shocktube":
            why = f"ic = '{s['scene']['ic']}' is not a shock tube"
        elif ref == "riemann" and s["physics"]["gravity"] != "none":
            why = "it has gravity"
        elif ref == "pancake1d":
            why = _pancake_misfit(s, 1)
        elif ref == "pancake2d":
            why = _pancake_misfit(s, 2)
        if why:
            raise SceneError(f"{where}: reference = '{ref}' does not fit run '{m.label}': {why}")
    if ref == "finest":
        sizes = {m.size for m in study.members if m.variant == study.members[0].variant}
        if len(sizes) < 2:
            raise SceneError(f"{where}: reference = 'finest' needs at least two sizes of '{study.size_key or 'size'}'")


def reference_profile(scene: Scene) -> Any:
    """The pancake reference Profile at the scene's t_end (stored or computed and cached)."""
    from .reference.profiles import reference_profile as profile
    return profile(round(scene["time"]["t_end"] / float(scene["zeldovich"]["a_c"]), 6))


# ------------------------------------------------------------------------------ code version
def code_version() -> str:
    """The package version, git revision and code digest (code_digest), as outputs show it."""
    from .driver import git_revision
    return f"{__version__}+{git_revision()}.{code_digest()}"


def code_digest() -> str:
    """A digest of what decides a run's result: the compiled engine and the Python that makes
    initial conditions and measures errors.  The cache key holds it (and not the git
    revision, so that a commit of documentation or of the study's own outputs reruns nothing)."""
    here = Path(__file__).resolve().parent
    files = []
    try:  # the extension where it is imported from (an editable install rebuilds it first)
        from . import _engine
        files.append(Path(_engine.__file__))
    except ImportError:
        pass
    for pattern in ("ic/*.py", "reference/*.py", "analysis/*.py", "engine.py", "driver.py", "scene.py", "probes.py"):
        files += sorted(here.glob(pattern))
    digest = hashlib.sha256()
    for f in files:
        digest.update(f.name.encode())
        digest.update(f.read_bytes())
    return digest.hexdigest()[:10]


def cache_key(member: Member, reference: str, digest: str) -> str:
    """The run's cache entry: its resolved scene, the reference and the code digest."""
    text = member.scene.to_text() + f"\nreference={reference}\ncode={__version__}.{digest}\n"
    return hashlib.sha256(text.encode()).hexdigest()[:24]


# ------------------------------------------------------------------------------ one run (worker)
def _coordinate(scene: Scene, x: np.ndarray, v: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """The 1D coordinate a 'finest' comparison interpolates in: the position along a shock
    tube's normal, a plane wave's Lagrangian distance from its central plane."""
    ic = scene["scene"]["ic"]
    if ic == "shocktube":
        from .analysis import along_normal
        return along_normal(scene, x, v)[0]
    from .analysis.pancake2d import lagrangian_normal
    if ic == "zeldovich":
        return np.abs(lagrangian_normal(scene, ids))
    from .analysis import lattice_positions, plane_wave_reference
    return np.mod(plane_wave_reference(scene).phase(lattice_positions(scene, ids)), 2.0 * np.pi)


def run_one(scene: Scene, reference: str, repeat: int) -> dict[str, Any]:
    """Run a scene `repeat` times in this process: timings (the minimum over repeats),
    counts, and the errors of the first run against the reference."""
    import resource

    from .driver import Run
    row: dict[str, Any] = {"load_1min": os.getloadavg()[0]}
    best: dict[str, float] = {}
    profile = None
    for k in range(max(1, repeat)):
        t0 = time.perf_counter()
        run = Run(scene)
        startup = time.perf_counter() - t0
        c0 = time.process_time()
        result = run.evolve(None, progress=False, figure=False)
        cpu = time.process_time() - c0
        for name, value in (("startup_s", startup), ("wall_s", result.wall), ("cpu_s", cpu)):
            best[name] = min(best.get(name, math.inf), value)
        if k == 0:
            gas = result.final_gas
            assert gas is not None
            n = int(gas.m.size)
            row.update(n_gas=n, steps=result.steps, particle_updates=n * result.steps,
                       neighbour_builds=int(result.pairs["builds"]), t_final=run.sim.time)
            row.update(_errors(scene, reference, run, gas))
            profile = {"coord": _coordinate(scene, gas.x, gas.v, gas.ids), "rho": gas.rho, "u": gas.u,
                       "x": gas.x[:, 0]}
        run.close()
    row.update(best)
    row["updates_per_s"] = row["particle_updates"] / row["wall_s"] if row["wall_s"] > 0 else float("nan")
    row["peak_mem_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    row["repeats"] = max(1, repeat)
    return row | {"profile": profile}


def _errors(scene: Scene, reference: str, run: Any, gas: Any) -> dict[str, float]:
    if reference == "riemann":
        from .analysis import along_normal, shocktube_l1
        s, vs = along_normal(scene, gas.x, gas.v)
        e = shocktube_l1(scene, s, gas.rho, vs, gas.pressure, run.sim.time)
        return {"L1_rho": e.rho, "L1_v": e.velocity, "L1_P": e.pressure}
    if reference == "pancake1d":
        from .analysis import pancake_errors
        e = pancake_errors(scene, gas.x[:, 0], gas.v[:, 0], gas.ids, gas.rho, gas.u, gas.h, reference_profile(scene))
        return {k: getattr(e, k) for k in METRICS["pancake1d"]}
    if reference == "pancake2d":
        from .analysis import pancake2d as pk
        from .probes import fold_run
        e = pk.errors(fold_run(scene, run.sim), reference_profile(scene))
        return {k: getattr(e, k) for k in METRICS["pancake2d"]}
    return {}                       # 'finest': compared after every run is done


def _worker(job_path: Path) -> int:
    """`python -m asph.study --worker JOB.json`: one run, its row to JOB's result file (JSON)
    and its final gas to JOB's profile file (.npz)."""
    job = json.loads(job_path.read_text())
    out = Path(job["result"])
    job.setdefault("profile", str(out).replace(".run.json", ".npz"))
    try:
        scene = Scene.from_text(job["scene_text"])
        row = run_one(scene, job["reference"], job["repeat"])
        profile = row.pop("profile")
        np.savez_compressed(job["profile"], **profile)
        row["status"] = "ok"
    except Exception as exc:  # recorded; the study goes on
        row = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
    out.write_text(json.dumps(row, default=float))
    return 0


def _child_env() -> dict[str, str]:
    """The environment of a run's process: without the parent's MPI singleton variables
    (a child must start its own), one thread per process."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMIX_", "OMPI_MCA_ess", "OMPI_MCA_orte",
           "OMPI_COMM_WORLD", "OMPI_FILE_LOCATION", "OMPI_UNIVERSE", "OMPI_FIRST_RANKS", "OMPI_APP_CTX",
           "OMPI_NUM_APP_CTX", "OMPI_MCA_pmix", "OMPI_ARGV", "OMPI_COMMAND"))}
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


# ------------------------------------------------------------------------------ the runner
def machine() -> dict[str, Any]:
    return {"machine": f"{platform.node()} {platform.machine()} ({os.cpu_count()} cpus, {platform.system()})",
            "cpus": os.cpu_count()}


def check_out(out: Path, name: str, force: bool) -> None:
    """A study folder is new, empty, or one this study wrote (study.json names it)."""
    if out.exists() and not out.is_dir():
        raise AsphError(f"output path '{out}' exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        marker = out / "study.json"
        try:
            owner = json.loads(marker.read_text())["study"] if marker.is_file() else None
        except (ValueError, KeyError):
            owner = None
        if owner != name:
            raise AsphError(f"output directory '{out}' exists, is not empty and is not study '{name}''s folder; "
                            "use --force to write into it")


def run_study(study: Study, out: Path, cache: Path, jobs: int = 1, repeat: int = 1, timeout: float = 0.0,
              progress: bool = True, force: bool = False, say: Any = print) -> list[dict[str, Any]]:
    """Run every run of the study that the cache does not hold; return one row per run."""
    check_out(out, study.name, force)
    version, digest = code_version(), code_digest()
    cache.mkdir(parents=True, exist_ok=True)
    rows: dict[int, dict[str, Any]] = {}
    todo = []
    for i, m in enumerate(study.members):
        key = cache_key(m, study.reference, digest)
        hit = cache / f"{key}.json"
        if hit.is_file():
            row = json.loads(hit.read_text())
            if row.get("status") == "ok" and row.get("repeats", 1) >= repeat:
                rows[i] = row | {"cached": True, "cache_key": key}
                continue
        todo.append((i, key))
    preflight(study, [study.members[i] for i, _ in todo])
    from tqdm import tqdm
    bar = tqdm(total=len(study.members), initial=len(rows), desc=f"study {study.name}", unit="run",
               disable=not progress, leave=True)
    running: dict[int, tuple[subprocess.Popen, str, float, Path]] = {}
    queue = list(todo)
    while queue or running:
        while queue and len(running) < max(1, jobs):
            i, key = queue.pop(0)
            m = study.members[i]
            job = cache / f"{key}.job"
            result = cache / f"{key}.run.json"
            result.unlink(missing_ok=True)
            job.write_text(json.dumps({"scene_text": m.scene.to_text(), "reference": study.reference,
                                       "repeat": repeat, "result": str(result),
                                       "profile": str(cache / f"{key}.npz")}))
            log = open(cache / f"{key}.log", "w")
            proc = subprocess.Popen([sys.executable, "-m", "asph.study", "--worker", str(job)], stdout=log,
                                    stderr=subprocess.STDOUT, env=_child_env())
            log.close()
            running[i] = (proc, key, time.perf_counter(), result)
            bar.set_postfix_str(m.label)
        time.sleep(0.05)
        for i in list(running):
            proc, key, started, result = running[i]
            late = timeout > 0 and time.perf_counter() - started > timeout
            if proc.poll() is None and not late:
                continue
            if late and proc.poll() is None:
                proc.kill()
                proc.wait()
                row = {"status": "failed", "error": f"timed out after {timeout:g} s"}
            elif result.is_file():
                row = json.loads(result.read_text())
            else:
                tail = (cache / f"{key}.log").read_text(errors="replace").strip().splitlines()[-3:]
                row = {"status": "failed", "error": f"the run's process exited with {proc.returncode}: "
                                                    + " | ".join(tail)}
            row.update(machine(), code_version=version, scene_hash=study.members[i].scene_hash, cache_key=key)
            if row["status"] == "ok":           # the log of a failed run stays, for its traceback
                (cache / f"{key}.json").write_text(json.dumps(row, default=float))
                (cache / f"{key}.log").unlink(missing_ok=True)
            (cache / f"{key}.job").unlink(missing_ok=True)
            result.unlink(missing_ok=True)
            rows[i] = row | {"cached": False}
            if row["status"] != "ok":
                bar.write(f"asph: study {study.name}: run '{study.members[i].label}' failed: {row['error']}")
            del running[i]
            bar.update(1)
    bar.close()
    table = [finish_row(study, m, rows[i]) for i, m in enumerate(study.members)]
    if study.reference == "finest":
        finest_errors(study, table, cache)
    mark_pareto(table, study.metric)
    return table


def preflight(study: Study, members: Sequence[Member]) -> None:
    """Before any run: every run to be made is set up as it will be (the engine reads its
    scene, its initial conditions are made and checked, the first forces computed), and a
    pancake reference that has to be computed is computed once (and cached) here."""
    from .driver import Run
    for m in members:
        where = f"study '{study.path}': run '{m.label}'"
        try:
            Run(m.scene).close()
        except FortranError as exc:
            raise FortranError(f"{where}: {exc}", code=exc.code) from None
        except AsphError as exc:
            raise SceneError(f"{where}: {exc}") from None
    if study.reference in ("pancake1d", "pancake2d") and members:
        for t in sorted({m.scene["time"]["t_end"] for m in members}):
            reference_profile(next(m.scene for m in members if m.scene["time"]["t_end"] == t))


def finish_row(study: Study, m: Member, row: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {"study": study.name, "run": m.label, "variant": m.variant, "size_key": study.size_key,
                           "size": m.size}
    out.update({k: v for k, v in m.values.items() if k != study.size_key})
    out["reference"] = study.reference_label
    out.update(row)
    return out


def finest_errors(study: Study, table: list[dict[str, Any]], cache: Path) -> None:
    """reference = 'finest': L1 of log10 rho and log10 u of every run against the finest run,
    interpolated in the 1D coordinate of _coordinate (the finest run's particles averaged in
    groups of one lattice row first)."""
    finest = study.finest()
    ref_row = next(r for r in table if r["run"] == finest.label)
    if ref_row.get("status") != "ok":
        for r in table:
            r.setdefault("error", "the finest run (the reference) failed")
        return
    with np.load(cache / f"{ref_row['cache_key']}.npz") as f:
        c, rho, u = (np.asarray(f[k]) for k in ("coord", "rho", "u"))
    order = np.argsort(c)
    group = max(1, int(round(c.size ** (1.0 - 1.0 / finest.scene.ndim))))
    nb = c.size // group

    def binned(a: np.ndarray) -> np.ndarray:
        return a[order][: nb * group].reshape(nb, group).mean(axis=1)

    cb, lr, lu = binned(c), binned(np.log10(rho)), binned(np.log10(u))
    for r in table:
        if r.get("status") != "ok":
            continue
        if r["run"] == finest.label:
            r.update(L1_logrho=float("nan"), L1_logu=float("nan"), error="the reference (finest run)")
            continue
        with np.load(cache / f"{r['cache_key']}.npz") as f:
            x, rh, uu = (np.asarray(f[k]) for k in ("coord", "rho", "u"))
        r["L1_logrho"] = float(np.mean(np.abs(np.log10(rh) - np.interp(x, cb, lr))))
        r["L1_logu"] = float(np.mean(np.abs(np.log10(uu) - np.interp(x, cb, lu))))


# ------------------------------------------------------------------------------ analysis
def _good(r: dict[str, Any], metric: str) -> bool:
    e, t = r.get(metric), r.get("wall_s")
    return r.get("status") == "ok" and isinstance(e, (int, float)) and isinstance(t, (int, float)) \
        and math.isfinite(e) and e > 0 and t > 0


def pareto(points: Sequence[tuple[float, float]]) -> list[bool]:
    """Which (time, error) points no other point beats in both (faster or as fast, and as
    accurate or more, one strictly)."""
    flags = []
    for i, (t, e) in enumerate(points):
        dominated = any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for j, (t2, e2) in enumerate(points) if j != i)
        flags.append(not dominated)
    return flags


def mark_pareto(table: list[dict[str, Any]], metric: str) -> None:
    good = [r for r in table if _good(r, metric)]
    for r, on in zip(good, pareto([(r["wall_s"], r[metric]) for r in good])):
        r["pareto"] = on
    for r in table:
        r.setdefault("pareto", False)


@dataclass
class PowerLaw:
    """log10 y = a + b log10 x by least squares, with what an error bar needs."""

    a: float
    b: float
    n: int
    xbar: float
    sxx: float
    s2: float               # residual variance (NaN with two points)
    x_range: tuple[float, float]

    @classmethod
    def fit(cls, x: Sequence[float], y: Sequence[float]) -> "PowerLaw":
        lx, ly = np.log10(np.asarray(x, dtype=float)), np.log10(np.asarray(y, dtype=float))
        n = lx.size
        xbar = float(lx.mean())
        sxx = float(np.sum((lx - xbar) ** 2))
        if n < 2 or sxx == 0.0:
            raise ValueError("a fit needs at least two different sizes")
        b = float(np.sum((lx - xbar) * (ly - ly.mean())) / sxx)
        a = float(ly.mean() - b * xbar)
        s2 = float(np.sum((ly - a - b * lx) ** 2) / (n - 2)) if n > 2 else float("nan")
        return cls(a=a, b=b, n=n, xbar=xbar, sxx=sxx, s2=s2, x_range=(float(10 ** lx.min()), float(10 ** lx.max())))

    @property
    def slope_error(self) -> float:
        return math.sqrt(self.s2 / self.sxx) if math.isfinite(self.s2) else float("nan")

    def __call__(self, x: float) -> tuple[float, float]:
        """The fitted value at x and its 1-sigma error bar as a factor (NaN with two points)."""
        lx = math.log10(x)
        se = math.sqrt(self.s2 * (1.0 / self.n + (lx - self.xbar) ** 2 / self.sxx)) if math.isfinite(self.s2) \
            else float("nan")
        return 10 ** (self.a + self.b * lx), 10 ** se

    def solve(self, y: float) -> float:
        """x where the fit reaches y."""
        return 10 ** ((math.log10(y) - self.a) / self.b)


@dataclass
class Fit:
    """One variant's fits error = C N^-p and time = D N^q over its resolved runs (N = gas particles)."""

    variant: str
    error: PowerLaw
    time: PowerLaw
    sizes: list[Any]
    n_of_size: list[tuple[float, float]]      # (size, N) of the fitted runs

    @property
    def p(self) -> float:
        return -self.error.b

    @property
    def q(self) -> float:
        return self.time.b

    @property
    def halving_cost(self) -> float:
        """The factor in time of half the error: N x 2^(1/p), time x 2^(q/p)."""
        return 2.0 ** (self.q / self.p) if self.p > 0 else float("inf")

    def time_for(self, error: float) -> tuple[float, float]:
        """(N, wall seconds) at which the fits reach `error`."""
        if self.p <= 0:
            return float("nan"), float("inf")
        n = self.error.solve(error)
        return n, self.time(n)[0]

    def n_for_size(self, size: float) -> float:
        """N (gas particles) of a size value: N ∝ size^d, d from the fitted runs."""
        s, n = np.log10(np.asarray(self.n_of_size, dtype=float)).T
        if s.size >= 2 and np.ptp(s) > 0:
            d = float(np.polyfit(s, n, 1)[0])
            d = round(d) if abs(d - round(d)) < 0.05 else d
        else:
            d = 1.0
        return float(10 ** (n[-1] + d * (math.log10(size) - s[-1])))


def fits(table: list[dict[str, Any]], metric: str, fit_from: int = 0) -> list[Fit]:
    out = []
    for variant in dict.fromkeys(r["variant"] for r in table):
        rows = [r for r in table if r["variant"] == variant and _good(r, metric)
                and (r.get("size") is None or r["size"] >= fit_from)]
        if len({r["n_gas"] for r in rows}) < 2:
            continue
        n = [r["n_gas"] for r in rows]
        out.append(Fit(variant=variant, error=PowerLaw.fit(n, [r[metric] for r in rows]),
                       time=PowerLaw.fit(n, [r["wall_s"] for r in rows]), sizes=[r["size"] for r in rows],
                       n_of_size=[(float(r["size"]), float(r["n_gas"])) for r in rows if r.get("size")]))
    return out


def _fmt_s(t: float) -> str:
    if not math.isfinite(t):
        return "inf s"
    if t >= 3600:
        return f"{t / 3600:.3g} h"
    return f"{t:.3g} s"


def summary_sentence(fitted: list[Fit], metric: str, target: float) -> str:
    """'for L1 log T = 0.05, asph needs X s and sph Y s; each halving of the error costs
    asph A x and sph B x the time' (from the fits; 'extrapolated' where N lies outside the runs)."""
    if not fitted:
        return "no fit: every variant needs successful runs at two sizes at least"
    name = METRIC_NAMES.get(metric, metric)
    needs, costs = [], []
    for f in fitted:
        n, t = f.time_for(target)
        if not math.isfinite(n):
            needs.append(f"{f.variant} does not converge (p = {f.p:.2f})")
        else:
            lo, hi = f.error.x_range
            note = "" if lo <= n <= hi else "extrapolated: "
            if n > 10.0 * hi:
                needs.append(f"{f.variant} does not get there (the fit needs N = {n:.2g}, {n / hi:.2g}x its "
                             "largest run)")
            else:
                needs.append(f"{f.variant} needs {_fmt_s(t)} ({note}N = {n:.3g})")
        costs.append(f"{f.variant} {f.halving_cost:.3g}x")

    def join(items: list[str]) -> str:
        return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]

    return f"for {name} = {target:g}, {join(needs)}; each halving of the error costs {join(costs)} the time"


def predict(fitted: list[Fit], size: float) -> list[dict[str, float]]:
    """Error and wall time of a run at `size` (the study's size key) from each variant's fits,
    with the 1-sigma error bar of the fit as a factor (NaN where two points gave the fit)."""
    out = []
    for f in fitted:
        n = f.n_for_size(size)
        e, de = f.error(n)
        t, dt = f.time(n)
        lo, hi = f.error.x_range
        out.append({"variant": f.variant, "size": size, "n_gas": n, "error": e, "error_factor": de,
                    "wall_s": t, "wall_factor": dt, "extrapolated": not lo <= n <= hi})
    return out


# ------------------------------------------------------------------------------ outputs
FIXED_COLUMNS = ["study", "run", "variant", "size_key", "size", "n_gas"]
RUN_COLUMNS = ["reference", "status", "error", "startup_s", "wall_s", "cpu_s", "steps", "particle_updates",
               "updates_per_s", "neighbour_builds", "peak_mem_mib", "repeats", "cached", "pareto", "t_final",
               "machine", "cpus", "load_1min", "code_version", "scene_hash"]


def columns(study: Study) -> list[str]:
    axes = [a.key for a in study.axes if a.key != study.size_key]
    return FIXED_COLUMNS + axes + ["reference", "status", "error"] + list(METRICS[study.reference]) + RUN_COLUMNS[3:]


def write_outputs(study: Study, table: list[dict[str, Any]], out: Path, cache: Path | None = None) -> dict[str, Path]:
    """study.csv, study.md, study.json and frontier.png in the study's folder (and, for the
    1D pancake, profiles.png: Paper I's Fig. 1 of every run, from the cached final states)."""
    out.mkdir(parents=True, exist_ok=True)
    cols = columns(study)
    with open(out / "study.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in table:
            w.writerow({k: _csv(r.get(k)) for k in cols})
    fitted = fits(table, study.metric, study.fit_from)
    target = study.target or _median_error(table, study.metric)
    sentence = summary_sentence(fitted, study.metric, target)
    (out / "study.md").write_text(markdown(study, table, fitted, sentence))
    (out / "study.json").write_text(json.dumps({"study": study.name, "metric": study.metric, "target": target,
                                                "reference": study.reference_label, "sentence": sentence,
                                                "rows": table}, indent=1, default=float))
    paths = {"csv": out / "study.csv", "markdown": out / "study.md", "json": out / "study.json"}
    figure = frontier_figure(study, table, fitted, out / "frontier.png")
    if figure is not None:
        paths["figure"] = figure
    if study.reference == "pancake1d" and cache is not None:
        paths["profiles"] = profiles_figure(study, table, cache, out / "profiles.png")
    return paths


def profiles_figure(study: Study, table: list[dict[str, Any]], cache: Path, path: Path) -> Path:
    """Paper I's Fig. 1 over the study's runs (asph.figures.pancake1d.pancake1d_figure)."""
    from .figures.pancake1d import pancake1d_figure
    curves = []
    sizes = sorted({r["size"] for r in table if r.get("size") is not None})
    variants = list(dict.fromkeys(m.variant for m in study.members))   # the frontier's colours
    for r, m in zip(table, study.members):
        npz = cache / f"{r.get('cache_key')}.npz"
        if r.get("status") != "ok" or not npz.is_file():
            continue
        with np.load(npz) as f:
            shade = 0.3 + 0.7 * (sizes.index(m.size) + 1) / len(sizes) if m.size in sizes else 1.0
            method = str(m.values.get("method", ""))
            curves.append({"label": m.label, "method": method, "colour": f"C{variants.index(m.variant) % 10}",
                           "shade": shade, "x": f["x"], "u": f["u"], "rho": f["rho"]})
    scene = study.members[0].scene
    return pancake1d_figure(scene, curves, scene["time"]["t_end"], path, reference_profile(scene))


def _median_error(table: list[dict[str, Any]], metric: str) -> float:
    errs = [r[metric] for r in table if _good(r, metric)]
    return float(f"{np.median(errs):.2g}") if errs else 0.0


def _csv(v: Any) -> Any:
    if isinstance(v, float):
        return f"{v:.6g}"
    return "" if v is None else v


def _md(v: Any, digits: int = 3) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else ""
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.{digits}g}"
    return str(v)


def markdown(study: Study, table: list[dict[str, Any]], fitted: list[Fit], sentence: str) -> str:
    loads = [r["load_1min"] for r in table if isinstance(r.get("load_1min"), (int, float))]
    machine_note = next((r["machine"] for r in table if r.get("machine")), platform.node())
    lines = [f"# Study `{study.name}`: error against wall time", "",
             f"`asph study {study.path.as_posix()}` (base scene `{study.scene_path.name}`). "
             f"Errors against **{study.reference_label}**. Frontier metric: `{study.metric}`.", "",
             f"Machine: {machine_note}; code {next((r['code_version'] for r in table if r.get('code_version')), '?')}. "
             + (f"Load average (1 min) at the runs' starts {min(loads):.1f}-{max(loads):.1f}: "
                "a shared, busy machine, so the times are upper bounds of an idle one." if loads else ""), "",
             "![frontier](frontier.png)", "", f"**{sentence[0].upper() + sentence[1:]}.**", ""]
    metrics = list(METRICS[study.reference])
    head = ["run", "N gas"] + [METRIC_NAMES.get(m, m) if m == study.metric else m for m in metrics] + \
        ["wall s", "CPU s", "start-up s", "steps", "updates/s", "builds", "peak MiB", "Pareto", "status"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in table:
        ok = r.get("status") == "ok"
        cells = [r["run"], _md(r.get("n_gas"))] + [_md(r.get(m)) for m in metrics] + \
            [_md(r.get(k)) for k in ("wall_s", "cpu_s", "startup_s", "steps")] + \
            [_md(r.get("updates_per_s"), 2), _md(r.get("neighbour_builds")), _md(r.get("peak_mem_mib"), 3),
             "**front**" if r.get("pareto") else "", "ok" if ok and not r.get("error") else (r.get("error") or "")]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"Fits over the runs with size >= {study.fit_from}" if study.fit_from else "Fits over every run",
              f"(N = gas particles; ± is one standard error of the slope, blank with two points):", "",
              "| variant | runs | error ∝ N^-p: p | time ∝ N^q: q | time per halving of the error |",
              "|---|---|---|---|---|"]
    for f in fitted:
        pe, qe = f.error.slope_error, f.time.slope_error
        lines.append(f"| {f.variant} | {f.error.n} | {f.p:.2f}" + (f" ± {pe:.2f}" if math.isfinite(pe) else "")
                     + f" | {f.q:.2f}" + (f" ± {qe:.2f}" if math.isfinite(qe) else "") + f" | {f.halving_cost:.3g}x |")
    lines.append("")
    return "\n".join(lines)


def frontier_figure(study: Study, table: list[dict[str, Any]], fitted: list[Fit], path: Path) -> Path | None:
    """Error against engine wall time, log-log: a line per variant through its sizes (each
    point labelled with its size), the Pareto front circled and joined, the fits dashed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    metric = study.metric
    good = [r for r in table if _good(r, metric)]
    if not good:
        return None
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    variants = list(dict.fromkeys(r["variant"] for r in table))
    markers = "osD^vP*X"
    for k, v in enumerate(variants):
        rows = sorted((r for r in good if r["variant"] == v), key=lambda r: r["n_gas"])
        if not rows:
            continue
        t = [r["wall_s"] for r in rows]
        e = [r[metric] for r in rows]
        line, = ax.loglog(t, e, "-", marker=markers[k % len(markers)], ms=5, lw=1.3, label=v, color=f"C{k % 10}")
        for r in rows:
            ax.annotate(str(r["size"]), (r["wall_s"], r[metric]), textcoords="offset points", xytext=(4, 4),
                        fontsize=7, color=line.get_color())
        f = next((f for f in fitted if f.variant == v), None)
        if f is not None:
            n = np.geomspace(f.error.x_range[0], f.error.x_range[1], 30)
            ax.loglog([f.time(x)[0] for x in n], [f.error(x)[0] for x in n], "--", lw=0.8, color=line.get_color(),
                      alpha=0.6)
    front = sorted((r for r in good if r.get("pareto")), key=lambda r: r["wall_s"])
    ax.loglog([r["wall_s"] for r in front], [r[metric] for r in front], "o", ms=12, mfc="none", mec="k", mew=1.2,
              label="Pareto front")
    ax.step([r["wall_s"] for r in front], [r[metric] for r in front], where="post", color="k", lw=0.6, alpha=0.5)
    ax.set_xlabel("engine wall time per run [s] (start-up excluded; min over repeats)")
    ax.set_ylabel(f"{METRIC_NAMES.get(metric, metric)}  ({metric})")
    ref = "the finest run (same code)" if study.reference == "finest" else REFERENCES[study.reference].split(" (")[0]
    ax.set_title(f"study {study.name}: error against {ref}\npoints labelled by {study.size_key or 'size'}; "
                 "dashed: the power-law fits", fontsize=9)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8)
    loads = [r["load_1min"] for r in good if isinstance(r.get("load_1min"), (int, float))]
    if loads:
        fig.text(0.01, 0.005, f"{good[0].get('machine', '')}; load average {min(loads):.1f}-{max(loads):.1f} "
                 f"(shared machine); code {good[0].get('code_version', '')}", fontsize=6, color="0.4")
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def load_results(out: Path, study: Study) -> list[dict[str, Any]]:
    marker = out / "study.json"
    if not marker.is_file():
        raise AsphError(f"no results of study '{study.name}' in '{out}': run `asph study {study.path}` first")
    data = json.loads(marker.read_text())
    if data.get("study") != study.name:
        raise AsphError(f"'{marker}' holds study '{data.get('study')}', not '{study.name}'")
    return data["rows"]


def list_runs(study: Study, cache: Path) -> str:
    """The runs a study makes and whether the cache holds them (`asph study --list`)."""
    digest = code_digest()
    buf = io.StringIO()
    buf.write(f"study {study.name}: {len(study.members)} runs against {study.reference_label}\n")
    for m in study.members:
        key = cache_key(m, study.reference, digest)
        buf.write(f"  {m.label:40} {'cached' if (cache / f'{key}.json').is_file() else 'to run'}\n")
    return buf.getvalue()


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) == 2 and argv[0] == "--worker":
        return _worker(Path(argv[1]))
    raise SystemExit("usage: python -m asph.study --worker JOB.json (the study runner's worker; use `asph study`)")


if __name__ == "__main__":
    sys.exit(main())
