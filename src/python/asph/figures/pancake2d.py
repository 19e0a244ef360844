"""Figures of the 2D tilted pancake (issue 6; Paper I's Fig. 2): the profile along the normal
against the 1D reference, and the particles with their smoothing ellipses.

`asph run runs/pancake2d_tilted.nml` draws both from its last snapshot (driver.Run.figure).
Several runs (e.g. SPH and ASPH, or three orientations) go into one comparison with

    python -m asph.figures.pancake2d out/a/snap_001.h5 out/b/snap_001.h5 --out fig2.png
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.colors  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..analysis import pancake2d as pk  # noqa: E402
from ..reference.profiles import reference_profile  # noqa: E402
from . import plots  # noqa: E402
from ..scene import Scene  # noqa: E402


def _label(scene: Scene) -> str:
    p = scene["physics"]
    n = ", ".join(str(int(c)) for c in scene["zeldovich"]["wavevector"][: scene.ndim])
    return f"{p['hydro'].upper()} ({p['viscosity']}), n = ({n}), {scene['zeldovich']['n_side']}^2"


def profile_figure(runs: Sequence[tuple[str, Scene, pk.Folded]], path: str | Path) -> Path:
    """Temperature, density and infall momentum of the gas against the distance from the
    central plane (log axis), every gas particle of the box folded onto the normal, in
    units of lambda_p (T in (H0 lambda_p)^2, p in H0 lambda_p), with the 1D reference."""
    a_over_ac = runs[0][2].a_over_ac
    ref = reference_profile(round(a_over_ac, 1)) if abs(a_over_ac - round(a_over_ac, 1)) < 1e-6 else None
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    colours = ["C3", "C0", "C2", "C1", "C4"]
    lines = []
    for k, (label, scene, f) in enumerate(runs):
        d = np.abs(f.s)
        c = colours[k % len(colours)]
        kw = dict(ms=1.5, alpha=0.6, color=c, rasterized=True, ls="none")
        axes[0].loglog(d, f.T, ".", label=label, **kw)
        axes[1].loglog(d, f.rho, ".", **kw)
        axes[2].semilogx(d, -f.p_in, ".", **kw)
        if ref is not None:
            e = pk.errors(f, ref)
            lines.append(f"{label}: L1 log T {e.l1_logT_shocked:.3f}, log rho {e.l1_logrho_shocked:.3f}; "
                         f"shock {e.shock_x:.4f} (ref {e.shock_x_ref:.4f}, {e.shock_error_h:+.2f} h_n)")
            for ax in axes:
                ax.axvline(e.shock_x, color=c, lw=0.6, ls=":")
    if ref is not None:
        for ax, field in zip(axes, ("T", "rho", "p")):
            ax.plot(ref.x, getattr(ref, field), "-", color="k", lw=1.0,
                    label="1D reference (n_gas = 4000)" if field == "T" else None)
            ax.axvline(ref.shock_x, color="k", lw=0.6, ls="--")
    for ax in axes:
        ax.set_xlim(1e-4, 0.5)
        ax.axvspan(1e-4, pk.CORE, color="0.93", zorder=-1)
        ax.set_xlabel("distance from the central plane / lambda_p")
    axes[0].set_ylabel("T_code / (H0 lambda_p)^2")
    axes[0].set_ylim(1e-9, 1e-2)
    axes[1].set_ylabel("rho_gas / mean")
    axes[1].set_ylim(0.2, 2e3)
    axes[2].set_ylabel("p . k^ sign(s) / (H0 lambda_p)   (outward momentum)")
    axes[0].legend(fontsize=7, loc="lower left", markerscale=4)
    title = f"2D pancake at a/a_c = {a_over_ac:.3g}: gas from the whole box folded onto the normal"
    if lines:
        title += "\n" + "\n".join(lines)
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def zoom_region(scene: Scene, half: float = 0.06) -> tuple[float, float, float, float]:
    """A square around the point of the central plane nearest the box centre."""
    g = pk.geometry(scene)
    c = np.full(g.normal.size, 0.5)
    p = c - ((c - g.centre) @ g.normal) * g.normal
    return (p[0] - half, p[0] + half, p[1] - half, p[1] + half)


def particles_figure(scene: Scene, f: pk.Folded, path: str | Path, region: tuple[float, float, float, float] | None = None,
                     scale: float = 0.3) -> Path:
    """Left: every gas particle at its position, coloured by T_code/(H0 lambda_p)^2 (log);
    right: the smoothing ellipses (ASPH: the length tensor H, semi-axes `scale` times the
    principal lengths; SPH: circles of radius scale h) in a zoomed region, same colours."""
    from matplotlib.patches import Rectangle
    region = region or zoom_region(scene)
    x0, x1, y0, y1 = region
    norm = matplotlib.colors.LogNorm(vmin=max(f.T.min(), 1e-10), vmax=f.T.max())
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 6.0), layout="constrained")
    sc = ax.scatter(f.x[:, 0], f.x[:, 1], c=f.T, s=1.5, cmap="inferno", norm=norm, rasterized=True)
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="C0", lw=1))
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title("gas particles coloured by temperature", fontsize=9)
    # periodic images near the region's edges
    shifts = [np.array([i, j]) for i in (-1, 0, 1) for j in (-1, 0, 1)]
    pos, idx = [], []
    for sh in shifts:
        y = f.x[:, :2] + sh
        sel = (y[:, 0] > x0 - 0.05) & (y[:, 0] < x1 + 0.05) & (y[:, 1] > y0 - 0.05) & (y[:, 1] < y1 + 0.05)
        pos.append(y[sel])
        idx.append(np.nonzero(sel)[0])
    pos, idx = np.concatenate(pos), np.concatenate(idx)
    lam = pk.geometry(scene).wavelength
    style = dict(cmap="inferno", norm=norm, edgecolors="k", linewidths=0.3)
    if f.H is not None:
        coll = plots.smoothing_ellipses(ax2, pos, scale, H=f.H[idx], **style)
        what = f"ASPH ellipses of H, semi-axes x {scale:g}"
    else:
        coll = plots.smoothing_ellipses(ax2, pos, scale, h=f.h_n[idx] * lam, **style)
        what = f"SPH circles of radius {scale:g} h"
    coll.set_array(f.T[idx])
    ax2.set_xlim(x0, x1)
    ax2.set_ylim(y0, y1)
    ax2.set_aspect("equal")
    ax2.set_xlabel("x")
    ax2.set_title(f"zoom: {what}", fontsize=9)
    fig.colorbar(sc, ax=[ax, ax2], label="T_code / (H0 lambda_p)^2", shrink=0.9)
    fig.suptitle(f"{scene.name} at a/a_c = {f.a_over_ac:.3g}: {_label(scene)}", fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figures(scene: Scene, snapshots: list[Path], out: Path) -> Path | None:
    """What `asph run` draws for a 2D pancake with gas: the profile comparison
    (<name>.png) and the particles (<name>_particles.png), from the last snapshot."""
    if not snapshots:
        return None
    scene_s, f = pk.fold_snapshot(snapshots[-1])
    path = profile_figure([(_label(scene_s), scene_s, f)], out / f"{scene.name}.png")
    particles_figure(scene_s, f, out / f"{scene.name}_particles.png")
    return path


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m asph.figures.pancake2d",
                                 description="compare 2D pancake snapshots along the normal with the 1D reference")
    ap.add_argument("snapshots", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=Path("pancake2d_profiles.png"))
    ap.add_argument("--particles", action="store_true", help="also draw each snapshot's particles figure")
    args = ap.parse_args(argv)
    runs = []
    for snap in args.snapshots:
        scene, f = pk.fold_snapshot(snap)
        runs.append((_label(scene), scene, f))
        if args.particles:
            particles_figure(scene, f, snap.with_name(snap.stem + "_particles.png"))
    print(profile_figure(runs, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
