"""The scenes' figures (matplotlib, Agg backend: no display needed)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.ticker  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402

import numpy as np  # noqa: E402

from ..analysis import along_normal, shocktube_exact, shocktube_l1  # noqa: E402
from ..scene import Scene  # noqa: E402


def shocktube_figure(scene: Scene, gas: dict[str, np.ndarray], t: float, path: str | Path) -> Path:
    """Density, velocity, pressure and internal energy against the coordinate along the
    tube's normal, with the exact solution.  In 2D and 3D every particle is drawn at its
    normal coordinate (the profile should not depend on the transverse ones).
    """
    from ..ic.shocktube import tube_geometry
    ndim = scene.ndim
    x, vx = along_normal(scene, gas["Coordinates"][:, :ndim], gas["Velocities"][:, :ndim])
    rho = gas["Density"]
    u = gas["InternalEnergy"]
    gamma = scene["hydro"]["gamma"]
    pres = gas.get("Pressure", (gamma - 1.0) * rho * u)
    xs = np.linspace(0.0, tube_geometry(scene)[1], 2000)
    ex = shocktube_exact(scene, xs, t)
    err = shocktube_l1(scene, x, rho, vx, pres, t)
    x0 = scene["shocktube"]["x0"]

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex=True)
    panels = [("density", rho, ex["rho"]), ("velocity", vx, ex["u"]),
              ("pressure", pres, ex["p"]), ("internal energy", u, ex["e"])]
    size = 4 if x.size < 2000 else 1
    for ax, (label, values, exact) in zip(axes.ravel(), panels):
        method = scene["physics"]["hydro"].upper()
        ax.plot(x, values, ".", ms=size, color="C0", label=f"{method}, {x.size} particles", rasterized=True)
        ax.plot(xs, exact, "-", color="k", lw=1, label="exact Riemann solution")
        ax.axvspan(x0 - 0.5, x0 + 0.5, color="0.92", zorder=-1)
        ax.set_ylabel(label)
    for ax in axes[1]:
        ax.set_xlabel("x" if scene["shocktube"]["lattice"] == "blocks" else "distance along the normal")
    axes[0, 0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{scene.name}: {scene.ndim}D shock tube at t = {t:g}   "
                 f"(L1 in the grey window: rho {err.rho:.2e}, v {err.velocity:.2e}, P {err.pressure:.2e})",
                 fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def noh_figure(scene: Scene, gas: dict[str, np.ndarray], t: float, path: str | Path) -> Path:
    """Density and radial velocity against the distance from the plane or point the Noh flow
    converges on, with the exact solution (asph.reference.noh)."""
    from ..reference.noh import NohSolution
    from ..stability import noh_distance
    g = scene["noh"]
    ndim = scene.ndim
    planar = g["geometry"] == "planar"
    exact = NohSolution(d=1 if planar else ndim, gamma=scene["hydro"]["gamma"], v_in=g["v_in"], rho0=g["rho0"])
    x = np.asarray(gas["Coordinates"])[:, :ndim]
    r = noh_distance(scene, x)
    rs = np.linspace(1e-6, max(float(r.max()), 1e-6), 2000)
    ex = exact.profile(rs, t)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    size = 4 if r.size < 2000 else 1
    axes[0].plot(r, gas["Density"], ".", ms=size, rasterized=True,
                 label=f"{scene['physics']['hydro'].upper()}, {r.size} particles")
    axes[0].plot(rs, ex["rho"], "-", color="k", lw=1, label="exact (Noh 1987)")
    axes[0].set_ylabel("density")
    axes[0].set_ylim(0.0, 1.3 * exact.rho_post)
    axes[0].legend(loc="upper right", fontsize=8)
    u = np.asarray(gas["InternalEnergy"])
    axes[1].plot(r, u, ".", ms=size, rasterized=True)
    axes[1].plot(rs, ex["u"], "-", color="k", lw=1)
    axes[1].set_ylabel("internal energy")
    for ax in axes:
        ax.set_xlabel("distance from the " + ("plane" if planar else "centre"))
        ax.set_xlim(0.0, min(float(r.max()), 3.0 * exact.shock_radius(t) + 1e-6))
    fig.suptitle(f"{scene.name}: Noh's implosion at t = {t:g}", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _read_all(snapshots: list[Path]) -> list:
    from ..snapshot import read_snapshot
    return [read_snapshot(p) for p in snapshots]


def zeldovich_figure(scene: Scene, snapshots: list[Path], path: str | Path) -> Path:
    """Dark-matter phase space along the wave normal, x.k^ against p.k^, at every output,
    with the exact Zel'dovich map (asph.reference.zeldovich), and the position error."""
    from ..analysis import lattice_positions, plane_wave_errors, plane_wave_reference
    ref = plane_wave_reference(scene)
    khat = ref.normal
    lam = ref.wavelength
    qc = np.asarray(scene["zeldovich"]["centre"][: scene.ndim])
    a_c = scene["zeldovich"]["a_c"]
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    for k, snap in enumerate(_read_all(snapshots)):
        if not snap.dm:
            continue
        a = snap.time
        x, p, ids = snap.dm["Coordinates"], snap.dm["Velocities"], snap.dm["ParticleIDs"]
        s = np.mod((x - qc) @ khat + 0.5 * lam, lam) - 0.5 * lam   # distance from the central plane
        colour = f"C{k % 10}"
        step = max(1, x.shape[0] // 4000)
        label = f"a/a_c = {a / a_c:.3g}"
        if a < a_c:
            err = plane_wave_errors(scene, x, p, ids, a)
            label += f" (max errors: x {err.position:.1e}, p {err.momentum:.1e}, rho {err.density:.1e})"
        ax.plot(s[::step], (p @ khat)[::step], ".", ms=2, color=colour, label=label, rasterized=True)
        qs = np.linspace(-0.5 * lam, 0.5 * lam, 801)
        qline = qc + qs[:, None] * khat
        xe = (ref.positions(qline, a) - qc) @ khat
        ax.plot(xe, ref.momenta(qline, a) @ khat, "-", color="k", lw=0.8)
        q = lattice_positions(scene, ids)
        dx = np.mod(x - ref.positions(q, a) + 0.5, 1.0) - 0.5
        sq = np.mod((q - qc) @ khat + 0.5 * lam, lam) - 0.5 * lam
        ax2.plot(sq[::step], (dx @ khat)[::step] / (ref.b(a) / ref.kmag), ".", ms=2, color=colour,
                 rasterized=True)
    ax.set_xlabel("x . k^ - x_c  (comoving, box units)")
    ax.set_ylabel("p . k^  (p = a^2 dx/dt, units L H0)")
    ax.set_title("phase space; black: exact Zel'dovich map")
    ax.legend(fontsize=7, loc="lower left")
    ax2.set_xlabel("q . k^ - q_c  (Lagrangian)")
    ax2.set_ylabel("(x - x_exact) . k^ / (b/|k|)")
    ax2.set_title("position error relative to the displacement amplitude")
    n = ", ".join(str(int(c)) for c in scene["zeldovich"]["wavevector"][: scene.ndim])
    fig.suptitle(f"{scene.name}: {scene.ndim}D dark-matter Zel'dovich pancake, k = 2 pi ({n})", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def growth_figure(scene: Scene, snapshots: list[Path], path: str | Path) -> Path:
    """The measured amplitude of the linear mode against a, with D(a) = a (EdS), and the
    relative deviation of D and of the momentum amplitude (∝ a^(3/2))."""
    from ..analysis import mode_amplitude
    rows = []
    for snap in _read_all(snapshots):
        part = snap.dm or snap.gas
        b, pa = mode_amplitude(scene, part["Coordinates"], part["Velocities"], part["ParticleIDs"])
        rows.append((snap.time, b, pa))
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    if rows:
        a, b, pa = (np.array(c) for c in zip(*rows))
        a0, b0, p0 = a[0], b[0], pa[0]
        grid = np.geomspace(a.min(), a.max(), 100)
        ax.loglog(a, b, "o", color="C0", label="measured amplitude b(a)")
        ax.loglog(grid, b0 * grid / a0, "-", color="k", lw=1, label="D(a) = a")
        ax2.semilogx(a, b / b0 / (a / a0) - 1.0, "o-", color="C0", label="b / (b0 a/a0) - 1")
        ax2.semilogx(a, pa / p0 / (a / a0) ** 1.5 - 1.0, "s--", color="C1",
                     label="p_amp / (p0 (a/a0)^1.5) - 1")
    for axis in (ax, ax2):                 # decade labels only on the log axis
        axis.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("a")
    ax.set_ylabel("mode amplitude b")
    ax.legend(fontsize=8)
    ax2.axhline(0.0, color="k", lw=0.5)
    for y in (-0.01, 0.01):
        ax2.axhline(y, color="0.6", lw=0.5, ls=":")
    ax2.set_xlabel("a")
    ax2.set_ylabel("relative deviation from linear theory")
    ax2.legend(fontsize=8)
    g = scene["linear_mode"]
    n = ", ".join(str(int(c)) for c in g["wavevector"][: scene.ndim])
    fig.suptitle(f"{scene.name}: linear growth of k = 2 pi ({n}), "
                 f"{g['n_side']}^{scene.ndim} particles, {scene['pm']['n_mesh']}^{scene.ndim} mesh", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def smoothing_ellipses(ax: Any, offsets: np.ndarray, scale: float, H: np.ndarray | None = None,
                       h: np.ndarray | None = None, **style: Any) -> Any:
    """Gas kernels drawn on `ax` (data units) with semi-axes `scale` times the principal
    smoothing lengths: the ellipses of the length tensors H (ASPH, shape (n, 2, 2)), or
    circles of radius scale h (SPH).  `style` goes to matplotlib's EllipseCollection."""
    from matplotlib.collections import EllipseCollection
    if H is not None:
        lam, vec = np.linalg.eigh(H)
        widths, heights = 2 * scale * lam[:, 1], 2 * scale * lam[:, 0]
        angle = np.degrees(np.arctan2(vec[:, 1, 1], vec[:, 0, 1]))   # direction of the longer axis
    else:
        widths = heights = 2 * scale * np.asarray(h)
        angle = np.zeros(widths.size)
    coll = EllipseCollection(widths, heights, angle, units="xy", offsets=offsets, offset_transform=ax.transData,
                             **style)
    ax.add_collection(coll)
    return coll


def ellipses_figure(snapshot_path: str | Path, path: str | Path, region: tuple[float, float, float, float] | None = None,
                    scale: float = 0.15, colour: str = "Density") -> Path:
    """The ASPH smoothing ellipses of the gas particles in a region (Paper I, Fig. 4 style).

    Each particle is drawn as the ellipse of its length tensor H with semi-axes `scale`
    times its principal smoothing lengths (Paper I draws 0.15), coloured by `colour`
    (a PartType0 dataset, log scale). 2D snapshots only; region = (x0, x1, y0, y1)
    (default: the central eighth of the box).
    """
    from ..snapshot import read_snapshot
    snap = read_snapshot(snapshot_path)
    if snap.ndim != 2:
        raise ValueError(f"{snapshot_path}: ellipses are drawn for 2D snapshots (this one is {snap.ndim}D)")
    if "SmoothingTensor" not in snap.gas:
        raise ValueError(f"{snapshot_path}: no SmoothingTensor (the run was not ASPH)")
    x = np.asarray(snap.gas["Coordinates"])[:, :2]
    H = np.asarray(snap.gas["SmoothingTensor"])
    box = np.asarray(snap.box_size)[:2]
    if region is None:
        c = box / 2
        half = box / 16
        region = (c[0] - half[0], c[0] + half[0], c[1] - half[1], c[1] + half[1])
    x0, x1, y0, y1 = region
    sel = (x[:, 0] >= x0) & (x[:, 0] <= x1) & (x[:, 1] >= y0) & (x[:, 1] <= y1)
    if not sel.any():
        raise ValueError(f"no gas particle in the region {region}")
    values = np.asarray(snap.gas[colour])[sel]
    fig, ax = plt.subplots(figsize=(7, 7 * (y1 - y0) / (x1 - x0) + 0.5))
    coll = smoothing_ellipses(ax, x[sel], scale, H=H[sel], cmap="viridis", norm=matplotlib.colors.LogNorm(),
                              edgecolors="k", linewidths=0.3)
    coll.set_array(values)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    fig.colorbar(coll, ax=ax, label=colour)
    ax.set_title(f"{Path(snapshot_path).name}: ASPH smoothing ellipses (semi-axes x {scale:g}) at "
                 f"t = {snap.time:g}", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def sedov_figure(scene: Scene, gas: dict[str, np.ndarray], t: float, path: str | Path) -> Path:
    """A point explosion: density and the particles' time bins against the distance from
    the centre, with the self-similar Sedov-Taylor density (asph.reference.sedov)."""
    from ..analysis import blast_shock_radius
    from ..reference.sedov import density_at, shock_radius
    nd = scene.ndim
    size = np.asarray(scene["box"]["size"][:nd], dtype=float)
    x = gas["Coordinates"][:, :nd]
    r = np.sqrt(np.sum((x - 0.5 * size) ** 2, axis=1))
    sd, gamma = scene["sedov"], scene["hydro"]["gamma"]
    rs = np.linspace(0.0, 0.5 * size.min(), 1000)
    ref = density_at(nd, gamma, sd["energy"], sd["rho0"], t, rs) if t > 0 else np.full_like(rs, sd["rho0"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    axes[0].plot(r, gas["Density"], ".", ms=1, color="C0", rasterized=True,
                 label=f"{scene['physics']['hydro'].upper()}, {r.size} particles")
    axes[0].plot(rs, ref, "-", color="k", lw=1, label="Sedov-Taylor (self-similar)")
    if t > 0:
        axes[0].axvline(float(shock_radius(nd, gamma, sd["energy"], sd["rho0"], t)), color="k", ls=":", lw=0.8)
        axes[0].set_title(f"shock radius: particles {blast_shock_radius(scene, x, gas['Density']):.4f}, "
                          f"self-similar {float(shock_radius(nd, gamma, sd['energy'], sd['rho0'], t)):.4f}",
                          fontsize=9)
    axes[0].set_xlabel("r")
    axes[0].set_ylabel("density")
    axes[0].legend(fontsize=8)
    if "TimeBin" in gas:
        axes[1].plot(r, gas["TimeBin"], ".", ms=1, color="C1", rasterized=True)
        axes[1].set_ylabel("time bin k (dt = dt_max / 2^k)")
    else:
        axes[1].text(0.5, 0.5, "timestep = 'global': no bins", ha="center", transform=axes[1].transAxes)
    axes[1].set_xlabel("r")
    fig.suptitle(f"{scene.name}: {nd}D point explosion at t = {t:g}", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
