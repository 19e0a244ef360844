"""The stability suite (issue 14, docs/stability.md): hard cases, each run small and its
numbers measured against an exact answer that shares nothing with the engine.

``asph check --stability`` prints the table; ``pytest -m stability`` asserts the same
bounds (tests/physics/test_stability.py).  A case is a scene (or a scene and particles
made here), a measurement of the final state, and for each measured number the exact
value and the bound it must stay within.  Cases that must fail (a collapsing timestep)
measure the error the engine raised instead.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from . import FortranError
from .scene import Scene

GAMMA = 5.0 / 3.0


@dataclass(frozen=True)
class Metric:
    """One measured number: its exact value (nan: none, only reported) and its bound."""

    name: str
    exact: float
    lo: float = -math.inf
    hi: float = math.inf

    def holds(self, value: float) -> bool:
        return bool(self.lo <= value <= self.hi)


@dataclass
class Case:
    """A scene to run to its end and what to measure in its last state."""

    name: str
    what: str
    scene_text: str
    metrics: tuple[Metric, ...]
    measure: Callable[[Scene, "Outcome"], dict[str, float]]
    particles: Callable[[Scene], object] | None = None   # GasParticles made here, else the scene's ic
    expect_error: bool = False                            # the run must stop with exit code 3
    slow: bool = False                                    # pytest: only in the slow suite (> ~10 s)
    sample: Callable[[Scene, object], object] | None = None   # taken from the running Simulation ...
    sample_every: float = 0.0                             # ... at the start and every this much time


@dataclass
class Outcome:
    """What a run left: the final gas (None after an error), tensors (ASPH), the error."""

    scene: Scene
    t: float = 0.0
    steps: int = 0
    wall: float = 0.0
    gas: object | None = None
    tensors: dict[str, np.ndarray] | None = None
    error: FortranError | None = None
    warnings: tuple[int, list[str]] = (0, [])             # the run's warnings (count, one line per kind)
    samples: list = field(default_factory=list)          # the case's samples during the run


@dataclass
class CaseResult:
    case: Case
    values: dict[str, float]
    outcome: Outcome
    ok: bool = field(init=False)

    def __post_init__(self) -> None:
        self.ok = all(m.holds(self.values.get(m.name, math.nan)) for m in self.case.metrics)


# ---------------------------------------------------------------------------------- running
def run_case(case: Case) -> CaseResult:
    """Run a case on this process (one MPI rank) and measure it."""
    from .driver import Run
    from .engine import Simulation
    scene = Scene.from_text(case.scene_text)
    out = Outcome(scene=scene)
    start = time.perf_counter()
    sim = None
    try:
        if case.particles is None:
            run = Run(scene)
            sim = run.sim
        else:
            sim = Simulation(scene)
            sim.load_gas(case.particles(scene))
        sim.on_warning = lambda line: None          # summarised in the table instead
        t_end = float(scene["time"]["t_end"])
        if case.sample is not None:
            out.samples.append(case.sample(scene, sim))
            for t in np.arange(sim.time + case.sample_every, t_end, case.sample_every):
                sim.evolve_to(float(t))
                out.samples.append(case.sample(scene, sim))
        sim.evolve_to(t_end)
        if case.sample is not None:
            out.samples.append(case.sample(scene, sim))
        out.gas = sim.gas()
        if scene["physics"]["hydro"] == "asph":
            out.tensors = sim.tensors()
    except FortranError as exc:
        if not case.expect_error or exc.code != 3:
            raise
        out.error = exc
    finally:
        if sim is not None:
            out.t = sim.time
            out.steps = sim.steps
            out.warnings = sim.warnings()
            sim.close()
    out.wall = time.perf_counter() - start
    return CaseResult(case=case, values=case.measure(scene, out), outcome=out)


def print_table(results: list[CaseResult], pending: list[tuple[str, str]] | None = None) -> None:
    """case | quantity | measured | exact | bound | ok, then the steps and wall time."""
    print(f"{'case':22s} {'quantity':26s} {'measured':>12s} {'exact':>10s} {'bound':>22s}  ok")
    for r in results:
        for m in r.case.metrics:
            v = r.values.get(m.name, math.nan)
            lo = "" if m.lo == -math.inf else f"{m.lo:.4g}"
            hi = "" if m.hi == math.inf else f"{m.hi:.4g}"
            bound = f"[{lo}, {hi}]" if lo and hi else (f">= {lo}" if lo else (f"<= {hi}" if hi else "reported"))
            exact = "" if math.isnan(m.exact) else f"{m.exact:.5g}"
            print(f"{r.case.name:22s} {m.name:26s} {v:12.5g} {exact:>10s} {bound:>22s}  "
                  f"{'yes' if m.holds(v) else 'NO'}")
        count, kinds = r.outcome.warnings
        warned = f", {count} warnings: " + "; ".join(k.split(":")[0] for k in kinds) if count else ""
        print(f"{'':22s} ({r.case.what}; {r.outcome.steps} steps, {r.outcome.wall:.1f} s{warned})")
    for name, why in pending or []:
        print(f"{name:22s} {'(not in the suite yet)':26s} {why}")


# ------------------------------------------------------------------------------- measuring
def _bin_medians(r: np.ndarray, q: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Median of q in each bin of r (nan where a bin is empty)."""
    idx = np.digitize(r, edges) - 1
    out = np.full(edges.size - 1, np.nan)
    for k in np.unique(idx[(idx >= 0) & (idx < edges.size - 1)]):
        out[k] = np.median(q[idx == k])
    return out


def noh_distance(scene: Scene, x: np.ndarray) -> np.ndarray:
    """Each particle's distance from the plane or point the Noh flow converges on."""
    g = scene["noh"]
    ndim = scene.ndim
    c = np.zeros(ndim) if not scene["box"]["periodic"] else np.asarray(g["centre"][:ndim], dtype=float)
    d = x - c
    if g["geometry"] == "planar":
        return np.abs(d[:, 0])
    return np.sqrt(np.sum(d**2, axis=1))


def noh_measure(scene: Scene, out: Outcome) -> dict[str, float]:
    """Post-shock density (the median over 0.5 r_s < r < 0.9 r_s, outside the wall-heating
    zone when its depth is below 0.5 r_s), shock radius (where the binned density crosses
    halfway from the exact pre- to post-shock value), the wall-heating depth (the distance
    from the centre within which the binned density stays below 0.9 of the plateau), and with ndim > 1 the transverse (planar) or
    tangential (radial) velocity rms over the shocked gas, in units of v_in."""
    from .reference.noh import NohSolution
    g = scene["noh"]
    gas = out.gas
    planar = g["geometry"] == "planar"
    exact = NohSolution(d=1 if planar else scene.ndim, gamma=scene["hydro"]["gamma"], v_in=g["v_in"],
                        rho0=g["rho0"])
    t = out.t
    r_s = exact.shock_radius(t)
    r = noh_distance(scene, gas.x)
    # bins of one post-shock spacing out to 2 r_s
    spacing = 1.0 / (g["n_side"] * exact.compression ** (1.0 / exact.d))
    edges = np.arange(0.0, 2.0 * r_s + spacing, spacing)
    med = _bin_medians(r, gas.rho, edges)
    centres = 0.5 * (edges[1:] + edges[:-1])
    ok = ~np.isnan(med)
    # the post-shock plateau: the median over 0.5 r_s < r < 0.9 r_s
    plateau = (r > 0.5 * r_s) & (r < 0.9 * r_s)
    rho_plateau = float(np.median(gas.rho[plateau])) if plateau.any() else math.nan
    # wall heating: from the centre out, the first bin at 0.9 of the plateau
    reached = np.nonzero(ok & (med >= 0.9 * rho_plateau))[0]
    depth = float(edges[reached[0]]) if reached.size else math.nan
    # shock: the outermost crossing of the density halfway between the measured plateau and
    # the exact pre-shock value (robust where the plateau itself is far from exact)
    mid = 0.5 * ((rho_plateau if not math.isnan(rho_plateau) else exact.rho_post) + exact.rho_pre(centres, t))
    above = np.nonzero(ok & (med > mid))[0]
    shock = math.nan
    if above.size:
        k = above[-1]
        shock = float(edges[k + 1])
        if k + 1 < med.size and ok[k + 1]:     # interpolate the crossing within the next bin
            f = (med[k] - mid[k]) / max(med[k] - med[k + 1], 1e-300)
            shock = float(centres[k] + min(max(f, 0.0), 1.0) * spacing)
    values = {"post-shock density": rho_plateau, "shock radius": shock, "wall-heating depth": depth,
              "density spread (rms/mean)": float(np.std(gas.rho[plateau]) / np.mean(gas.rho[plateau]))
              if plateau.any() else math.nan}
    if scene.ndim > 1:
        shocked = r < 0.9 * r_s
        if planar:
            vt = gas.v[shocked, 1:]
        else:
            d = gas.x[shocked] - (np.asarray(g["centre"][:scene.ndim]) if scene["box"]["periodic"] else 0.0)
            rhat = d / np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
            vt = gas.v[shocked] - np.sum(gas.v[shocked] * rhat, axis=1)[:, None] * rhat
        values["transverse v rms / v_in"] = float(np.sqrt(np.mean(np.sum(vt**2, axis=1)))) / g["v_in"]
    if out.tensors is not None:
        values["max aspect ratio"] = float(np.max(out.tensors["h_max"] / out.tensors["h_min"]))
    return values


def shock_tube_measure(scene: Scene, out: Outcome) -> dict[str, float]:
    """Medians of the density and pressure in the two star regions (the middle 60 % of each,
    between the left wave's tail, the contact and the right wave) against the exact
    Riemann solution, and the right shock's position (halfway density crossing)."""
    from .reference.riemann import solve
    st = scene["shocktube"]
    gamma = scene["hydro"]["gamma"]
    sol = solve((st["rho_l"], st["v_l"], st["p_l"]), (st["rho_r"], st["v_r"], st["p_r"]), gamma)
    t, x0 = out.t, st["x0"]
    w = sol.wave_positions(t, x0)
    x = out.gas.x[:, 0]
    values: dict[str, float] = {}

    def middle(a: float, b: float) -> np.ndarray:
        return (x > a + 0.2 * (b - a)) & (x < b - 0.2 * (b - a))

    left, right = middle(w["left_tail"], w["contact"]), middle(w["contact"], w["right_tail"])
    values["star density L / exact"] = float(np.median(out.gas.rho[left])) / sol.rho_star_left
    values["star density R / exact"] = float(np.median(out.gas.rho[right])) / sol.rho_star_right
    both = left | right
    values["star pressure / exact"] = float(np.median(out.gas.pressure[both])) / sol.p_star
    # the right shock: the last particle (going right) above the halfway density
    if sol.right_wave == "shock":
        half = 0.5 * (sol.rho_star_right + st["rho_r"])
        beyond = (x > w["contact"]) & (x < w["right_head"] + 0.25)
        xs = x[beyond & (out.gas.rho > half)]
        values["right shock position"] = float(xs.max()) if xs.size else math.nan
    # no particle crossed another near the interface: sorted by position, ids still increase
    near = np.abs(x - x0) <= 0.5
    ids = out.gas.ids[near][np.argsort(x[near])]
    values["particle order kept"] = float(np.all(np.diff(ids) > 0))
    return values


# ---------------------------------------------------------------------------------- scenes
def noh_scene(name: str, ndim: int, hydro: str, geometry: str, n_side: int, size: float, t_end: float,
              periodic: bool = True, extra: str = "", sizes: tuple[float, ...] | None = None) -> str:
    sides = list(sizes or [size] * ndim)
    centre = ", ".join(f"{s / 2:g}" for s in sides)
    box = ", ".join(f"{s:g}" for s in sides)
    return (f"&scene name = '{name}' ndim = {ndim} ic = 'noh' /\n"
            f"&box size = {box} periodic = {'.true.' if periodic else '.false.'} /\n"
            f"&physics hydro = '{hydro}' viscosity = 'monaghan' /\n"
            f"&noh geometry = '{geometry}' n_side = {n_side} centre = {centre} /\n"
            f"&time t_end = {t_end:g} /\n" + extra)


def shock_tube_scene(name: str, p_l: float, p_r: float, v_l: float, v_r: float, rho_r: float,
                     n_left: int, t_end: float) -> str:
    return (f"&scene name = '{name}' ndim = 1 ic = 'shocktube' /\n&box size = 2.0 periodic = .true. /\n"
            f"&physics hydro = 'sph' viscosity = 'monaghan' /\n"
            f"&shocktube x0 = 1.0 rho_l = 1.0 p_l = {p_l!r} v_l = {v_l!r} rho_r = {rho_r!r} p_r = {p_r!r} "
            f"v_r = {v_r!r} n_left = {n_left} /\n&time t_end = {t_end:g} /\n")


def _p_for_mach(mach: float, rho: float = 1.0, v: float = 1.0) -> float:
    """The pressure of gas at density rho whose sound speed is v / mach."""
    return rho * (v / mach) ** 2 / GAMMA


def noh_metrics(d: int, t: float, rho_tol: float, r_tol: float, planar_2d: bool = False,
                asph: bool = False) -> tuple[Metric, ...]:
    """Post-shock density within rho_tol, shock radius within r_tol (absolute), depth reported."""
    from .reference.noh import NohSolution
    ex = NohSolution(d=d)
    ms = [Metric("post-shock density", ex.rho_post, ex.rho_post * (1 - rho_tol), ex.rho_post * (1 + rho_tol)),
          Metric("shock radius", ex.shock_radius(t), ex.shock_radius(t) - r_tol, ex.shock_radius(t) + r_tol),
          Metric("wall-heating depth", math.nan),
          Metric("density spread (rms/mean)", 0.0, hi=0.1)]
    if planar_2d:
        ms.append(Metric("transverse v rms / v_in", 0.0, hi=1e-3))
    if asph:
        ms.append(Metric("max aspect ratio", math.nan, hi=1000.0 * (1 + 1e-9)))
    return tuple(ms)


def error_measure(scene: Scene, out: Outcome) -> dict[str, float]:
    """A case that must stop: exit code 3, and the facts it carries."""
    e = out.error
    if e is None:
        return {"stopped with exit 3": 0.0}
    return {"stopped with exit 3": 1.0, "at step": float(e.step if e.step is not None else -1),
            "particle id": float(e.particle if e.particle is not None else -1),
            "dt": float(e.dt or 0.0)}


# ----------------------------------------------------------------------------- Sedov
def sedov_scene(name: str, ndim: int, n_side: int, t_end: float, timestep: str, hydro: str = "sph",
                h_factor: float | None = None) -> str:
    box = ", ".join(["1.0"] * ndim)
    smoothing = f"&smoothing h_factor = {h_factor!r} /\n" if h_factor is not None else ""
    return (f"&scene name = '{name}' ndim = {ndim} ic = 'sedov' /\n&box size = {box} periodic = .true. /\n"
            f"&physics hydro = '{hydro}' viscosity = 'monaghan' /\n" + smoothing +
            f"&time t_end = {t_end!r} cfl = 0.15 timestep = '{timestep}' /\n&sedov n_side = {n_side} /\n")


def sedov_measure(scene: Scene, out: Outcome) -> dict[str, float]:
    """The shock radius (asph.analysis.blast_shock_radius: the midpoint of the binned
    density's peak and its outer half-way point) over the self-similar R(t)
    (asph.reference.sedov), the total energy's drift against the exact initial energy
    (E + u_background M: the IC shares E exactly), the smallest u over the background's
    (no negative energy), and the peak density (reported; (gamma + 1)/(gamma - 1) = 4 behind
    an ideal shock, lower where the jump is smoothed)."""
    from .analysis import blast_shock_radius
    from .reference.sedov import shock_radius
    sd = scene["sedov"]
    gas = out.gas
    gamma = scene["hydro"]["gamma"]
    r_ref = float(shock_radius(scene.ndim, gamma, sd["energy"], sd["rho0"], out.t))
    volume = float(np.prod(scene["box"]["size"][:scene.ndim]))
    e0 = sd["energy"] + sd["u_background"] * sd["rho0"] * volume
    e = float(np.sum(gas.m * (0.5 * np.sum(gas.v**2, axis=1) + gas.u)))
    values = {"shock radius / exact": blast_shock_radius(scene, gas.x, gas.rho) / r_ref,
              "energy drift dE/E": e / e0 - 1.0,
              "min u / u_background": float(gas.u.min()) / sd["u_background"],
              "peak density": float(gas.rho.max())}
    if out.tensors is not None:
        values["max aspect ratio"] = float(np.max(out.tensors["h_max"] / out.tensors["h_min"]))
    return values


def sedov_metrics(r_tol: float, asph: bool = False) -> tuple[Metric, ...]:
    ms = [Metric("shock radius / exact", 1.0, 1.0 - r_tol, 1.0 + r_tol),
          Metric("energy drift dE/E", 0.0, -1e-3, 1e-3),
          Metric("min u / u_background", 1.0, lo=0.5),     # u <= 0 would stop the run (exit 3)
          Metric("peak density", 4.0)]
    if asph:
        ms.append(Metric("max aspect ratio", math.nan, hi=1000.0 * (1 + 1e-9)))
    return tuple(ms)


# ----------------------------------------------------------------- extreme anisotropy
def compression_particles(scene: Scene):
    """A 2D lattice of n x n particles (unit box, unit density) in the homologous flow
    v_x = -(x - 1/2) / t_c, v_y = 0: ballistic, it compresses the gas along x by
    1 / (1 - t/t_c) (1000x at t = 0.999 t_c), with cold gas (u = 1e-10)."""
    from .ic.particles import GasParticles
    n = 32
    q = (np.arange(n) + 0.5) / n
    x = np.stack([a.ravel() for a in np.meshgrid(q, q, indexing="ij")], axis=1)
    v = np.zeros_like(x)
    v[:, 0] = -(x[:, 0] - 0.5)                 # t_c = 1
    m = np.full(n * n, 1.0 / (n * n))
    h = scene["smoothing"]["h_factor"] / n
    return GasParticles(x=x, v=v, m=m, u=np.full(n * n, 1e-10), h=np.full(n * n, h),
                        ids=np.arange(1, n * n + 1, dtype=np.int64))


def compression_measure(scene: Scene, out: Outcome) -> dict[str, float]:
    """Density against the exact 1/(1 - t) over the sheet's interior columns (away from its
    two free faces: the outermost 4 columns of 32 on each side), and the tensors."""
    gas = out.gas
    t = out.t
    width = 1.0 - t                                       # the sheet spans 1/2 +- width/2
    xi = (gas.x[:, 0] - 0.5) / width                      # the Lagrangian coordinate - 1/2
    interior = np.abs(xi) < 0.5 - 4.0 / 32
    exact = 1.0 / (1.0 - t)
    tens = out.tensors
    aspect = tens["h_max"] / tens["h_min"]
    return {"compression": exact,
            "density / exact (median)": float(np.median(gas.rho[interior])) / exact,
            "density / exact (worst)": float(np.max(np.abs(gas.rho[interior] / exact - 1.0))),
            "max aspect ratio": float(aspect.max()),
            "min principal length": float(tens["h_min"].min())}


def sheet_crossings(ids: np.ndarray, x: np.ndarray) -> np.ndarray:
    """1D: the places (in Lagrangian order) where neighbouring sheets are out of their
    order, x_{k+1} < x_k (a crossing; the periodic seam, a jump of about -L, aside)."""
    order = np.argsort(ids)                   # ids follow the lattice (Lagrangian) order
    d = np.diff(x[order])
    return np.nonzero((d < 0.0) & (d > -0.5))[0]


def pancake1d_sample(scene: Scene, sim: object) -> int:
    """The gas sheets out of their Lagrangian order now."""
    g = sim.gas()
    return int(sheet_crossings(g.ids, g.x[:, 0]).size)


def pancake1d_measure(scene: Scene, out: Outcome) -> dict[str, float]:
    """The 1D pancake: the most gas sheets out of their Lagrangian order at any sample
    (every half a_c) and at the end."""
    last = float(sheet_crossings(out.gas.ids, out.gas.x[:, 0]).size)
    return {"sheets crossed (any sample)": float(max(out.samples, default=0)),
            "sheets crossed at the end": last, "steps": float(out.steps)}


def pancake1d_case_scene(name: str, a_over_ac: float, sets: tuple[str, ...]) -> str:
    """runs/pancake1d.nml (N = 128) to a/a_c with `sets`, as scene text."""
    from .resources import scene_file
    a = a_over_ac / 7.0
    return Scene.read(scene_file("pancake1d.nml"), [f"scene.name='{name}'", f"time.t_end={a!r}",
                                                      f"time.outputs={a!r}", *sets]).to_text()


def pancake2d_case_scene(name: str, n_side: int, a_over_ac: float, sets: tuple[str, ...]) -> str:
    """runs/pancake2d_tilted.nml at n_side^2 gas + dark matter, mesh 2 n_side, to a/a_c."""
    from .resources import scene_file
    a = a_over_ac / 7.0
    return Scene.read(scene_file("pancake2d_tilted.nml"),
                      [f"scene.name='{name}'", f"zeldovich.n_side={n_side}", f"pm.n_mesh={2 * n_side}",
                       f"time.t_end={a!r}", f"time.outputs={a!r}", *sets]).to_text()


def pancake2d_sample(scene: Scene, sim: object) -> tuple[float, float, float, float]:
    """(a, K, U, W) for the Layzer-Irvine residual (asph.analysis.pancake2d.energies)."""
    from .probes import state_energies
    return state_energies(scene, sim)


def pancake2d_measure(scene: Scene, out: Outcome) -> dict[str, float]:
    """The tilted pancake's last state: the rms gas velocity along the plane over that
    along its normal, the tensors (positive definite, within aspect_max and the length
    limits), and the largest Layzer-Irvine residual |C|/(a|W|) over the samples from the
    caustic on (and, reported, before it: at 32^2 the residual's own mesh potential is
    coarse, 1.5-3 % at a < 0.5 a_c, where the energies are small)."""
    from .analysis.pancake2d import geometry, layzer_irvine
    normal = np.asarray(geometry(scene).normal, dtype=float)
    normal = normal / np.linalg.norm(normal)
    along = np.array([-normal[1], normal[0]])
    v = out.gas.v
    ratio = math.sqrt(float(np.mean((v @ along) ** 2)) / float(np.mean((v @ normal) ** 2)))
    H = out.tensors["H"]
    lam = np.linalg.eigvalsh(0.5 * (H + np.transpose(H, (0, 2, 1))))
    ap = scene["asph"]
    side = min(scene["box"]["size"][:2])
    h_min = ap["h_min"] or 1e-5 * max(scene["box"]["size"][:2])
    h_max = ap["h_max"] or side / 8.0
    lengths = np.concatenate([out.tensors["h_min"], out.tensors["h_max"]])
    li = layzer_irvine(out.samples)
    a = np.array([sample[0] for sample in out.samples[1:]])
    a_c = float(scene["zeldovich"]["a_c"])
    inside = bool(np.all(lengths >= h_min * (1 - 1e-9)) and np.all(lengths <= h_max * (1 + 1e-9)))
    return {"along / normal v rms": ratio,
            "smallest H eigenvalue": float(lam[:, 0].min()),
            "max aspect ratio": float((lam[:, 1] / lam[:, 0]).max()),
            "lengths within h_min, h_max": 1.0 if inside else 0.0,
            "Layzer-Irvine residual": float(li[a >= a_c].max()),
            "Layzer-Irvine before a_c": float(li[a < a_c].max()),
            "steps": float(out.steps)}


# --------------------------------------------------------------------------------- the suite
def cases(quick: bool = False) -> list[Case]:
    """The suite.  Sizes are small: the whole suite runs in ~1-2 minutes on one core."""
    from .reference.noh import NohSolution
    out: list[Case] = []
    t = 0.6
    # measured numbers of every case: docs/stability.md
    out.append(Case("noh1d_sph", "planar Noh, SPH, 200 particles, t = 0.6",
                    noh_scene("noh1d_sph", 1, "sph", "planar", 100, 2.0, t),
                    noh_metrics(1, t, 0.01, 0.01), noh_measure))
    out.append(Case("noh1d_asph", "planar Noh, ASPH, 200 particles, t = 0.6",
                    noh_scene("noh1d_asph", 1, "asph", "planar", 100, 2.0, t),
                    noh_metrics(1, t, 0.01, 0.01), noh_measure))
    # the wall has no mirror particles: its wall-heating zone is ~15x deeper and pushes the
    # shock out (docs/stability.md), hence the wider bounds
    out.append(Case("noh1d_wall", "planar Noh into a reflecting wall, one output at t = 0.6, 200 particles",
                    noh_scene("noh1d_wall", 1, "sph", "planar", 200, 1.0, t, periodic=False),
                    noh_metrics(1, t, 0.03, 0.05), noh_measure))
    out.append(Case("noh2d_planar_asph", "planar Noh in 2D, ASPH, 96 x 12 particles, t = 1",
                    noh_scene("noh2d_planar_asph", 2, "asph", "planar", 32, 3.0, 1.0, sizes=(3.0, 0.375)),
                    noh_metrics(1, 1.0, 0.02, 0.03, planar_2d=True, asph=True), noh_measure, slow=True))
    # 32^2 particles: the shock is 4 pre-shock spacings out at t = 0.6; SPH's post-shock
    # density is 17-21 % low there (12 % at 48^2)
    out.append(Case("noh2d_cyl_sph", "cylindrical Noh, SPH, 32^2 particles, t = 0.6",
                    noh_scene("noh2d_cyl_sph", 2, "sph", "radial", 20, 1.6, t),
                    noh_metrics(2, t, 0.25, 0.04), noh_measure))
    out.append(Case("noh2d_cyl_asph", "cylindrical Noh, ASPH, 32^2 particles, t = 0.6",
                    noh_scene("noh2d_cyl_asph", 2, "asph", "radial", 20, 1.6, t),
                    noh_metrics(2, t, 0.25, 0.04, asph=True), noh_measure, slow=True))
    # 16^3: the shock is 1.6 pre-shock spacings out at t = 0.3; unresolved (docs/stability.md),
    # bounded only against blowing up
    out.append(Case("noh3d_sph", "spherical Noh, SPH, 16^3 particles, t = 0.3 (unresolved)",
                    noh_scene("noh3d_sph", 3, "sph", "radial", 16, 1.0, 0.3),
                    (Metric("post-shock density", 64.0, 4.0, 80.0), Metric("shock radius", 0.1, 0.05, 0.3),
                     Metric("wall-heating depth", math.nan)), noh_measure, slow=True))
    # the strong 1D cases of issue 14
    for name, what, p_l, p_r, v, rho_r in (
            ("tube_p1e5", "shock tube, pressure ratio 1e5 (rho 1 | 0.125)", 1.0, 1e-5, 0.0, 0.125),
            ("streams_mach800", "colliding streams v = +-1 at Mach 800", _p_for_mach(800), _p_for_mach(800), 1.0, 1.0),
            ("streams_mach8e4", "colliding streams v = +-1 at Mach 8e4", _p_for_mach(8e4), _p_for_mach(8e4), 1.0,
             1.0)):
        text = shock_tube_scene(name, p_l, p_r, v, -v, rho_r, 800 if name == "tube_p1e5" else 200, 0.2)
        from .reference.riemann import solve
        sol = solve((1.0, v, p_l), (rho_r, -v, p_r), GAMMA)
        x_shock = 1.0 + sol.s_right_head * 0.2 if sol.right_wave == "shock" else math.nan
        out.append(Case(name, what + ", t = 0.2", text,
                        (Metric("star density L / exact", 1.0, 0.99, 1.01),
                         Metric("star density R / exact", 1.0, 0.99, 1.01),
                         Metric("star pressure / exact", 1.0, 0.99, 1.01),
                         Metric("right shock position", x_shock, x_shock - 0.01, x_shock + 0.01),
                         Metric("particle order kept", 1.0, 1.0, 1.0)),
                        shock_tube_measure))
    # Sedov-Taylor blasts (E = 1 in cold gas, u = 1e-6: Mach ~ 10^3 at the shock), global
    # step and time bins; measured numbers: docs/stability.md
    out.append(Case("sedov2d_global", "Sedov 2D, SPH, 32^2 particles, global step, t = 0.06",
                    sedov_scene("sedov2d_global", 2, 32, 0.06, "global"), sedov_metrics(0.06), sedov_measure))
    out.append(Case("sedov2d_bins", "Sedov 2D, SPH, 32^2 particles, time bins, t = 0.06",
                    sedov_scene("sedov2d_bins", 2, 32, 0.06, "bins"), sedov_metrics(0.06), sedov_measure))
    out.append(Case("sedov2d_asph_bins", "Sedov 2D, ASPH, 32^2 particles, time bins, t = 0.06",
                    sedov_scene("sedov2d_asph_bins", 2, 32, 0.06, "bins", hydro="asph"), sedov_metrics(0.06, asph=True),
                    sedov_measure))
    out.append(Case("sedov3d_global", "Sedov 3D, SPH, 16^3 particles (h_factor 1.0), global step, t = 0.03",
                    sedov_scene("sedov3d_global", 3, 16, 0.03, "global", h_factor=1.0), sedov_metrics(0.06),
                    sedov_measure, slow=True))
    out.append(Case("sedov3d_bins", "Sedov 3D, SPH, 16^3 particles (h_factor 1.0), time bins, t = 0.03",
                    sedov_scene("sedov3d_bins", 3, 16, 0.03, "bins", h_factor=1.0), sedov_metrics(0.06),
                    sedov_measure, slow=True))
    out.append(Case("compress1000_asph", "ASPH 2D, cold gas compressed 1000x along x (homologous), 32^2",
                    "&scene name = 'compress1000' ndim = 2 /\n&box size = 1.0, 1.0 periodic = .true. /\n"
                    "&physics hydro = 'asph' viscosity = 'none' /\n&time t_end = 0.999 /\n",
                    (Metric("compression", 1000.0, 999.0, 1001.0),
                     Metric("density / exact (median)", 1.0, 0.98, 1.02),
                     Metric("density / exact (worst)", 0.0, hi=0.05),
                     # the limit holds; the shape lags the flow by 1000^(C_H/2) at tensor_coeff
                     # C_H = 0.2 (first order: 496 measured, 501 predicted)
                     Metric("max aspect ratio", 1000.0 ** 0.9, 400.0, 1000.0 * (1 + 1e-9)),
                     Metric("min principal length", math.nan, lo=0.0)),
                    compression_measure, particles=compression_particles))
    # caustics (issue 14): the 1D pancake to 10 a_c, no gas sheet out of its Lagrangian order
    # at any sample; ASPH with the pair safety net widened to the kernel's sound-crossing time
    # (switch_sound = 1; at the default 0 four sheets cross from 4 a_c), SPH with h_rule =
    # 'density' (Paper I's pseudo3d h lets 16 cross at the centre); docs/stability.md
    a_c = 1.0 / 7.0
    out.append(Case("pancake1d_asph_10ac", "1D pancake N = 128 to 10 a_c, ASPH, switch_sound = 1",
                    pancake1d_case_scene("pancake1d_asph_10ac", 10.0, ("viscosity.switch_sound=1.0",)),
                    (Metric("sheets crossed (any sample)", 0.0, 0.0, 0.0),
                     Metric("sheets crossed at the end", 0.0, 0.0, 0.0), Metric("steps", math.nan)),
                    pancake1d_measure, slow=True, sample=pancake1d_sample, sample_every=0.5 * a_c))
    out.append(Case("pancake1d_sph_10ac", "1D pancake N = 128 to 10 a_c, SPH + Monaghan, h_rule = 'density'",
                    pancake1d_case_scene("pancake1d_sph_10ac", 10.0, (
                        "physics.hydro='sph'", "physics.viscosity='monaghan'", "smoothing.h_rule='density'")),
                    (Metric("sheets crossed (any sample)", 0.0, 0.0, 0.0),
                     Metric("sheets crossed at the end", 0.0, 0.0, 0.0), Metric("steps", math.nan)),
                    pancake1d_measure, slow=True, sample=pancake1d_sample, sample_every=0.5 * a_c))
    # the tilted 2D pancake at 32^2 to 5 a_c (ASPH, switch_sound = 1): planar, every H
    # positive definite within its limits, Layzer-Irvine residual < 1 % from a_c on (energies
    # every 0.05 a_c)
    out.append(Case("pancake2d_tilted_5ac", "tilted 2D pancake, 32^2 gas + DM, PM 64^2, to 5 a_c, ASPH, "
                    "switch_sound = 1",
                    pancake2d_case_scene("pancake2d_tilted_5ac", 32, 5.0, ("viscosity.switch_sound=1.0",)),
                    (Metric("along / normal v rms", 0.0, 0.0, 1e-3),
                     Metric("smallest H eigenvalue", math.nan, lo=1e-300),
                     Metric("max aspect ratio", math.nan, 1.0, 1000.0 * (1 + 1e-9)),
                     Metric("lengths within h_min, h_max", 1.0, 1.0, 1.0),
                     Metric("Layzer-Irvine residual", 0.0, 0.0, 0.01),
                     Metric("Layzer-Irvine before a_c", math.nan), Metric("steps", math.nan)),
                    pancake2d_measure, slow=True, sample=pancake2d_sample, sample_every=0.05 * a_c))
    out.append(Case("collapsing_dt", "Sod whose step (7.5e-4 of the interval) is below a floor of 1e-2",
                    "&scene name = 'collapse' ndim = 1 ic = 'shocktube' /\n&box size = 2.0 /\n"
                    "&shocktube n_left = 200 /\n&time t_end = 0.2 dt_min_fraction = 0.01 /\n",
                    (Metric("stopped with exit 3", 1.0, 1.0, 1.0), Metric("at step", 1.0, 1.0, 1.0)),
                    error_measure, expect_error=True))
    del NohSolution
    if quick:
        out = [c for c in out if c.name in ("noh1d_sph", "noh1d_wall", "streams_mach800", "collapsing_dt")]
    return out


#: Cases of issue 14 not in the suite (they do not meet the issue's bounds); their rows are kept here.
PENDING = [("pancake1d to 10 a_c, SPH pseudo3d", "a limitation of Paper I's h rule: 16 sheets cross within 0.04 h of "
                                                "the centre; in the suite with h_rule 'density' (0); docs/stability.md"),
           ("pancake1d to 10 a_c, ASPH", "in the suite with switch_sound = 1 (0 crossings); the default 0 (Paper I) "
                                         "lets 4 cross; docs/stability.md"),
           ("pancake2d tilted 64^2 to 5 a_c", "not met at the defaults (along-plane v 0.22 of normal: over-flattened "
                                              "kernels in the sheet); met with aspect_max 20 + switch_sound 1 (1.9e-6, "
                                              "1697 steps, 605 s); 32^2 in the suite; docs/stability.md")]


def main(quick: bool = False) -> int:
    results = []
    for case in cases(quick):
        results.append(run_case(case))
    print_table(results, PENDING)
    bad = [r.case.name for r in results if not r.ok]
    print(f"asph: stability suite: {len(results) - len(bad)} of {len(results)} cases within their bounds"
          + (f"; outside: {', '.join(bad)}" if bad else ""))
    return 0 if not bad else 3


# ------------------------------------------------------ the planar instability's experiments
def static_lattice(h_factor: float, compression: float, hydro: str = "sph", shaped: bool = False,
                   times: tuple[float, ...] = (0.2, 0.5, 1.0), comm: object | None = None) -> list[dict[str, float]]:
    """A periodic 2D lattice at rest, compressed `compression` x along x (12 rows along y of
    spacing 1/48, rho = compression, u = 0.5): nothing drives it, so any velocity grows from
    round-off.  `shaped` (ASPH): start from H = h_factor diag(dx, dy), the kernel of the
    lattice, instead of an isotropic one.  Returns, per time, the rms velocity, the
    density range and the run's warnings (count, one line per kind; docs/stability.md)."""
    from .engine import Simulation
    from .ic.particles import GasParticles
    ny, d = 12, 0.25 / 12
    nx = int(round(1.0 / (d / compression)))
    qx = (np.arange(nx) + 0.5) / nx
    qy = (np.arange(ny) + 0.5) * d
    x = np.stack([a.ravel() for a in np.meshgrid(qx, qy, indexing="ij")], axis=1)
    n = x.shape[0]
    m = np.full(n, compression * 0.25 / n)
    scene = Scene.from_text(f"&scene ndim = 2 /\n&box size = 1.0, 0.25 /\n&physics hydro = '{hydro}' /\n"
                            f"&smoothing h_factor = {h_factor!r} /\n&time t_end = {max(times)!r} /\n")
    sim = Simulation(scene, comm)
    sim.on_warning = lambda line: None        # counted in the rows, not printed
    h = np.full(n, h_factor * np.sqrt(m[0] / compression))
    sim.load_gas(GasParticles(x=x, v=np.zeros_like(x), m=m, u=np.full(n, 0.5), h=h,
                              ids=np.arange(1, n + 1, dtype=np.int64)))
    if shaped:
        tensors = np.zeros((n, 2, 2))
        tensors[:, 0, 0] = h_factor * d / compression
        tensors[:, 1, 1] = h_factor * d
        sim.load_tensors(tensors)
    rows = []
    try:
        for t in times:
            sim.evolve_to(t)
            g = sim.gas()
            rows.append({"t": t, "steps": sim.steps, "v_rms": float(np.sqrt(np.mean(np.sum(g.v**2, axis=1)))),
                         "rho_min": float(g.rho.min()), "rho_max": float(g.rho.max()),
                         "h_over_dy": float(np.mean(g.h)) / d, "warnings": sim.warnings()})
    finally:
        sim.close()
    return rows


def planar_noh(overrides: tuple[str, ...] = (), times: tuple[float, ...] = (0.3, 0.6, 1.0),
               width: float = 0.5) -> list[dict[str, float]]:
    """The planar 2D Noh (box 3 x width, n_side = 48, SPH unless overridden) with scene
    overrides ('smoothing.h_factor=1.6', "physics.hydro='asph'"): per time, the transverse
    velocity rms over the shocked gas (r < 0.9 r_s) and its density range."""
    from .driver import Run
    scene = Scene.from_text(noh_scene("noh2d_planar", 2, "sph", "planar", 48, 3.0, max(times), sizes=(3.0, width)))
    for item in overrides:
        scene = scene.with_override(item)
    run = Run(scene)
    rows = []
    start = time.perf_counter()
    try:
        for t in times:
            run.sim.evolve_to(t)
            g = run.sim.gas()
            shocked = noh_distance(scene, g.x) < 0.9 * t / 3.0
            rows.append({"t": t, "steps": run.sim.steps, "vy_rms": float(np.sqrt(np.mean(g.v[shocked, 1] ** 2))),
                         "rho_min": float(g.rho[shocked].min()), "rho_median": float(np.median(g.rho[shocked])),
                         "rho_max": float(g.rho[shocked].max()), "wall_s": time.perf_counter() - start})
    finally:
        run.close()
    return rows


# --------------------------------------------------------------------------------- caustics
def pancake1d_crossings(method: str = "asph", n_side: int = 128,
                        stops: tuple[float, ...] = (2.0, 5.0, 10.0),
                        sets: tuple[str, ...] = ()) -> list[dict[str, float]]:
    """Paper I's 1D pancake (runs/pancake1d.nml; method 'asph': ASPH + shock tracking, 'sph':
    SPH + Monaghan + pseudo3d h; `sets`: further scene overrides) to the given a/a_c: per
    stop the steps, the number of neighbouring gas sheets out of Lagrangian order (a
    crossing; the periodic seam aside), and where the crossings lie: the largest distance
    from the centre in units of the particle's h, and the largest switch state among the
    crossing particles (shock tracking: 0 means the viscosity was off there)."""
    from .driver import Run
    a_c = 1.0 / 7.0
    extra = sets
    sets = [f"zeldovich.n_side={n_side}", f"time.t_end={max(stops) * a_c!r}",
            "time.outputs=" + ", ".join(repr(s * a_c) for s in stops)]
    if method == "sph":
        sets += ["physics.hydro='sph'", "physics.viscosity='monaghan'", "smoothing.h_rule='pseudo3d'"]
    sets += list(extra)
    from .resources import scene_file
    scene = Scene.read(scene_file("pancake1d.nml"), sets)
    run = Run(scene)
    rows = []
    try:
        for s in stops:
            run.sim.evolve_to(s * a_c)
            g = run.sim.gas()
            order = np.argsort(g.ids)                 # ids follow the lattice (Lagrangian) order
            x = g.x[order, 0]
            bad = sheet_crossings(g.ids, g.x[:, 0])
            where = np.abs(x[bad] - scene["zeldovich"]["centre"][0]) / g.h[order][bad]
            switch = np.maximum(g.viscosity_on[order][bad], g.viscosity_on[order][bad + 1])
            rows.append({"a_over_ac": s, "steps": run.sim.steps, "crossings": int(bad.size),
                         "max distance / h": float(where.max()) if bad.size else math.nan,
                         "max switch": float(switch.max()) if bad.size else math.nan})
    finally:
        run.close()
    return rows
