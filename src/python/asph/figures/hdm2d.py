"""Figures and numbers of the 2D HDM universe (Paper I's Figs. 3-5; issue 12), from its
snapshots (arrays in, numbers out; asph.analysis.hdm2d does the analysis):

* <name>_fig3.png: the gas at z = 0 in the paper's temperature bins (T / 2.57e9 K), the
  zoom box around the pancake the finder picked and the line-cut segment;
* <name>_fig4.png: the zoom: dark matter (dots) and gas by temperature bin above, the
  gas's H ellipses (semi-axes x 0.15) below;
* <name>_fig5.png: the line cut: T and rho of the gas in a band along the pancake's normal
  against log distance from its central plane, with the fitted 1D reference pancake;
* <name>_power.png: the DM power spectrum at z = 24, 9, 4, 1, 0 against linear theory;
* <name>_numbers.json: the numbers of docs/hdm2d.md (line cut, pancake, Layzer-Irvine,
  P(k) growth against D = a and against 2LPT of the same realisation, temperature
  histogram, health).

`asph run runs/hdm2d.nml` draws them at the end; for existing snapshots

    python -m asph.figures.hdm2d out/hdm2d
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..analysis import hdm2d  # noqa: E402
from ..scene import Scene  # noqa: E402

BIN_STYLE = (("0.75", "."), ("C0", "o"), ("C2", "s"), ("C1", "^"), ("C3", "*"))
ZOOM_HALF = 0.06           # half side of the zoom box (L_box units)
BAND_HALF = 0.02           # half width of the line-cut band along the central plane
CUT_DEPTH = 0.2            # the cut extends this far on each side of the central plane


def _read(path: Path) -> Any:
    from ..snapshot import read_snapshot
    return read_snapshot(path)


def _h_normal(gas: dict, normal: np.ndarray) -> np.ndarray:
    if "SmoothingTensor" in gas:
        H = np.asarray(gas["SmoothingTensor"])[:, :2, :2]
        Hn = H @ normal
        return np.sqrt(np.sum(Hn * Hn, axis=1))
    return np.asarray(gas["SmoothingLength"], dtype=float)


def health(scene: Scene, snap: Any) -> dict[str, Any]:
    """No NaN, u > 0, every H symmetric positive definite within [h_min, h_max] and the
    aspect limit: numbers of one snapshot."""
    gas = snap.gas
    out: dict[str, Any] = {"a": float(snap.time)}
    arrays = {k: np.asarray(v) for k, v in gas.items() if np.issubdtype(np.asarray(v).dtype, np.floating)}
    if snap.dm:
        arrays.update({f"dm_{k}": np.asarray(v) for k, v in snap.dm.items()
                       if np.issubdtype(np.asarray(v).dtype, np.floating)})
    out["finite"] = all(bool(np.all(np.isfinite(v))) for v in arrays.values())
    out["u_min"] = float(np.min(gas["InternalEnergy"]))
    out["u_positive"] = bool(out["u_min"] > 0)
    if "SmoothingTensor" in gas:
        H = np.asarray(gas["SmoothingTensor"])[:, :2, :2]
        lam = np.linalg.eigvalsh(H)
        asp = scene["asph"]
        h_min = asp["h_min"] or 1e-5
        h_max = asp["h_max"] or 1.0 / 8.0
        out.update({"H_symmetric": float(np.max(np.abs(H - np.swapaxes(H, 1, 2)))),
                    "H_min_eigenvalue": float(lam.min()), "H_max_eigenvalue": float(lam.max()),
                    "H_positive_definite": bool(lam.min() > 0), "h_min": h_min, "h_max": h_max,
                    "H_within_limits": bool(lam.min() >= h_min * (1 - 1e-9) and lam.max() <= h_max * (1 + 1e-9)),
                    "aspect_max": float(np.max(lam[:, 1] / lam[:, 0])), "aspect_limit": float(asp["aspect_max"])})
    code = snap.code or {}
    out["steps"] = int(code.get("Steps", -1)) if "Steps" in code else None
    return out


def _all(snap: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    parts = [snap.gas] + ([snap.dm] if snap.dm else [])
    x = np.concatenate([np.asarray(p["Coordinates"])[:, :2] for p in parts])
    v = np.concatenate([np.asarray(p["Velocities"])[:, :2] for p in parts])
    m = np.concatenate([np.asarray(p["Masses"]) for p in parts])
    return x, v, m


def layzer_irvine(scene: Scene, snaps: list[Any]) -> dict[str, Any]:
    """|C(a)|/(a|W|) of PHYSICS.md §8.1 at the snapshots: K, U from the particles, W from
    the independent numpy PM (asph.analysis.pancake2d.mesh_potential_energy) on the scene's mesh,
    and int (K + U) da piecewise as a power law between the snapshots (exact for K ∝ a)."""
    from ..analysis.pancake2d import energies
    rows = []
    for snap in snaps:
        x, v, m = _all(snap)
        K, U, W = energies(x, v, m, np.asarray(snap.gas["Masses"]), np.asarray(snap.gas["InternalEnergy"]),
                           float(snap.time), int(scene["pm"]["n_mesh"]))
        rows.append((float(snap.time), K, U, W))
    arr = np.asarray(rows)
    a, K, U, W = arr.T
    f = K + U
    integ = [0.0]
    for k in range(1, a.size):
        a1, a2, f1, f2 = a[k - 1], a[k], f[k - 1], f[k]
        if f1 > 0 and f2 > 0:
            al = np.log(f2 / f1) / np.log(a2 / a1)
            seg = f1 * a1 * ((a2 / a1) ** (al + 1) - 1) / (al + 1) if abs(al + 1) > 1e-12 else f1 * a1 * np.log(a2 / a1)
        else:
            seg = 0.5 * (f1 + f2) * (a2 - a1)
        integ.append(integ[-1] + seg)
    E = a * (K + U + W)
    C = E - E[0] + np.asarray(integ)
    rel = np.abs(C[1:]) / (a[1:] * np.abs(W[1:]))
    return {"a": a.tolist(), "K": K.tolist(), "U": U.tolist(), "W": W.tolist(),
            "residual": rel.tolist(), "max_residual": float(rel.max()) if rel.size else float("nan")}


# ----------------------------------------------------------------------------- figures
def fig3(scene: Scene, snap: Any, T: np.ndarray, pan: hdm2d.Pancake | None, path: Path) -> Path:
    x = np.asarray(snap.gas["Coordinates"])[:, :2]
    fig, ax = plt.subplots(figsize=(8, 8))
    idx = np.digitize(T, hdm2d.T_BINS[1:-1])
    for b, (label, (colour, marker)) in enumerate(zip(hdm2d.T_LABELS, BIN_STYLE)):
        sel = idx == b
        ax.plot(x[sel, 0], x[sel, 1], marker, ms=1.0 if b == 0 else 2.0, color=colour, ls="none",
                label=f"T/2.57e9 K {label} ({sel.sum()})", rasterized=True)
    if pan is not None:
        from matplotlib.patches import Rectangle
        c = pan.centre
        ax.add_patch(Rectangle((c[0] - ZOOM_HALF, c[1] - ZOOM_HALF), 2 * ZOOM_HALF, 2 * ZOOM_HALF, fill=False,
                               ec="k", lw=1.0))
        seg = np.array([c - CUT_DEPTH / 2 * pan.normal, c + CUT_DEPTH / 2 * pan.normal])
        ax.plot(seg[:, 0], seg[:, 1], "-", color="k", lw=0.8)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel("x / L_box")
    ax.set_ylabel("y / L_box")
    ax.legend(fontsize=7, loc="upper right", markerscale=3, framealpha=0.9)
    p = scene["physics"]
    ax.set_title(f"{scene.name}: gas at z = {1 / snap.time - 1:.2g} ({p['hydro'].upper()}, {p['viscosity']}); "
                 f"box: Fig. 4's zoom, line: Fig. 5's cut", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def fig4(scene: Scene, snap: Any, T: np.ndarray, pan: hdm2d.Pancake, path: Path, scale: float = 0.15) -> Path:
    from . import plots
    c = pan.centre
    x = np.asarray(snap.gas["Coordinates"])[:, :2]
    d = hdm2d._min_image(x - c)
    sel = np.all(np.abs(d) < ZOOM_HALF, axis=1)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7, 13))
    if snap.dm:
        dd = hdm2d._min_image(np.asarray(snap.dm["Coordinates"])[:, :2] - c)
        dsel = np.all(np.abs(dd) < ZOOM_HALF, axis=1)
        ax.plot(dd[dsel, 0], dd[dsel, 1], ".", ms=0.8, color="0.6", ls="none", label="dark matter", rasterized=True)
    idx = np.digitize(T, hdm2d.T_BINS[1:-1])
    for b, (label, (colour, marker)) in enumerate(zip(hdm2d.T_LABELS, BIN_STYLE)):
        s2 = sel & (idx == b)
        if s2.any():
            ax.plot(d[s2, 0], d[s2, 1], marker, ms=4 if b else 1.5, color=colour if b else "k", mfc="none" if b else "k",
                    ls="none", label=f"gas, T/2.57e9 K {label}")
    ax.legend(fontsize=7, loc="upper right", framealpha=0.9)
    style = dict(facecolors="none", edgecolors="k", linewidths=0.5)
    if "SmoothingTensor" in snap.gas:
        plots.smoothing_ellipses(ax2, d[sel], scale, H=np.asarray(snap.gas["SmoothingTensor"])[sel][:, :2, :2],
                                 **style)
        ax2.set_title(f"H ellipses (semi-axes x {scale:g})", fontsize=9)
    else:
        plots.smoothing_ellipses(ax2, d[sel], scale, h=np.asarray(snap.gas["SmoothingLength"])[sel], **style)
        ax2.set_title(f"SPH circles (radius {scale:g} h)", fontsize=9)
    for a_ in (ax, ax2):
        a_.set_xlim(-ZOOM_HALF, ZOOM_HALF)
        a_.set_ylim(-ZOOM_HALF, ZOOM_HALF)
        a_.set_aspect("equal")
        a_.set_xlabel(f"x - {c[0]:.3f}  (L_box)")
        a_.set_ylabel(f"y - {c[1]:.3f}  (L_box)")
    ax.set_title(f"{scene.name}: zoom on the pancake at ({c[0]:.3f}, {c[1]:.3f}), normal "
                 f"({pan.normal[0]:.3f}, {pan.normal[1]:.3f})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def line_cut(scene: Scene, snap: Any, T: np.ndarray, pan: hdm2d.Pancake, family: hdm2d.Family
             ) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
    """The band, its fit and the metrics of the line cut."""
    gas = snap.gas
    x = np.asarray(gas["Coordinates"])[:, :2]
    sel, s, t = hdm2d.band(x, pan, BAND_HALF, CUT_DEPTH)
    if sel.size < 10:
        return None
    p_n = np.asarray(gas["Velocities"])[sel, :2] @ pan.normal
    a = float(snap.time)
    fit = hdm2d.fit_pancake(s, p_n, T[sel], a, family)
    if fit is None:
        return None
    d = s - fit.s0
    omega_b = float(scene["cosmology"]["omega_b"])
    rho = np.asarray(gas["Density"])[sel] / omega_b
    ref = hdm2d.reference_cut(fit, family, a, d, omega_b)
    T_ref = hdm2d.temperature_paper(scene, ref["T_code"] / (float(scene["hydro"]["gamma"]) - 1.0), a)
    h_n = _h_normal(gas, pan.normal)[sel]
    shocked = (np.abs(d) < fit.shock_half) & (np.abs(d) > 1e-3 * fit.wavelength)
    l1T = float(np.mean(np.abs(np.log10(T[sel][shocked]) - np.log10(T_ref[shocked])))) if shocked.any() else None
    l1r = float(np.mean(np.abs(np.log10(rho[shocked]) - np.log10(ref["rho"][shocked])))) if shocked.any() else None
    n_gas_side = int(scene["gaussian_field"]["n_side"]) // int(scene["gaussian_field"]["gas_stride"])
    numbers = {"pancake": pan.as_dict(), "fit": fit.as_dict(),
               "central_plane_point": [float(v) for v in np.mod(pan.centre + fit.s0 * pan.normal, 1.0)],
               "band_half_width": BAND_HALF, "band_particles": int(sel.size), "shocked_in_band": int(shocked.sum()),
               "l1_logT": l1T, "l1_logrho": l1r,
               "shock_separation_over_Lbox": 2.0 * fit.shock_half,
               "smallest_resolved_length_over_Lbox": float(np.min(h_n[shocked])) if shocked.any() else None,
               "median_h_normal_shocked_over_Lbox": float(np.median(h_n[shocked])) if shocked.any() else None,
               "gas_particles_per_pancake_per_dimension": float(fit.wavelength * n_gas_side)}
    arrays = {"d": d, "T": T[sel], "rho": rho, "p_n": p_n - fit.drift, "T_ref": T_ref, "rho_ref": ref["rho"],
              "p_ref": ref["p"]}
    return numbers, arrays


def fig5(scene: Scene, cut: tuple[dict[str, Any], dict[str, np.ndarray]], family: hdm2d.Family, a: float,
         path: Path) -> Path:
    numbers, arr = cut
    fit = numbers["fit"]
    lam = fit["wavelength"]
    d = arr["d"]
    side = d > 0
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    grid = np.geomspace(1e-4, CUT_DEPTH, 400)
    fitobj = hdm2d.PancakeFit(**fit)
    ref = hdm2d.reference_cut(fitobj, family, a, grid, float(scene["cosmology"]["omega_b"]))
    T_ref = hdm2d.temperature_paper(scene, ref["T_code"] / (float(scene["hydro"]["gamma"]) - 1.0), a)
    for ax, key, yref, label in ((axes[0], "T", T_ref, "T / 2.57e9 K"), (axes[1], "rho", ref["rho"], "rho_gas / mean"),
                                 (axes[2], "p_n", -ref["p"], "infall momentum (p - drift) . n (L H0)")):
        y = arr[key] if key != "p_n" else -np.sign(d) * arr["p_n"]
        ax.plot(np.abs(d[side]), y[side], "o", mfc="none", ms=4, color="C0", label="gas, + side")
        ax.plot(np.abs(d[~side]), y[~side], "s", mfc="none", ms=3, color="C1", label="gas, - side")
        ax.plot(grid, yref, "-", color="k", lw=1.0, label=f"1D pancake (lambda = {lam:.3f}, b = {fit['b']:.2f})")
        ax.axvline(fit["shock_half"], color="k", ls=":", lw=0.7)
        ax.set_xscale("log")
        if key != "p_n":
            ax.set_yscale("log")
        ax.set_xlabel("distance from the central plane / L_box")
        ax.set_ylabel(label)
        ax.set_xlim(1e-4, CUT_DEPTH)
    axes[0].legend(fontsize=7, loc="lower left")
    l1 = (f"L1 log T {numbers['l1_logT']:.3f}, log rho {numbers['l1_logrho']:.3f}"
          if numbers["l1_logT"] is not None else "no shocked gas in the band")
    fig.suptitle(f"{scene.name}: line cut through the pancake (band |t| < {BAND_HALF:g}); shocks at "
                 f"+-{fit['shock_half']:.4f}, drift {fit['drift']:+.4f}, {l1}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


POWER_Z = (24.0, 9.0, 4.0, 1.0, 0.0)


def power_table(scene: Scene, snaps: list[Any], species: str = "dm", mesh: int = 0, top: int = 64
                ) -> list[dict[str, Any]]:
    rows = []
    n_mesh = mesh or int(scene["pm"]["n_mesh"])
    for snap in snaps:
        parts = {"dm": [snap.dm], "gas": [snap.gas], "all": [snap.gas, snap.dm]}[species]
        parts = [p for p in parts if p]
        x = np.concatenate([np.asarray(p["Coordinates"])[:, : snap.ndim] for p in parts])
        m = np.concatenate([np.asarray(p["Masses"]) for p in parts])
        ns, P, counts = hdm2d.power_spectrum(x, m, n_mesh, min(top, n_mesh // 2 - 1))
        row = {"a": float(snap.time), "n": ns.tolist(), "P": P.tolist(), "modes": counts.tolist()}
        if scene["scene"]["ic"] == "gaussian_field":
            exp, real = hdm2d.linear_power(scene, ns, float(snap.time))
            row.update({"P_linear_expected": exp.tolist(), "P_linear_realised": real.tolist()})
        rows.append(row)
    return rows


def power_figure(scene: Scene, rows: list[dict[str, Any]], path: Path, species: str = "dm") -> Path:
    fig, ax = plt.subplots(figsize=(8, 6))
    for k, row in enumerate(rows):
        c = f"C{k % 10}"
        z = 1 / row["a"] - 1
        ax.loglog(row["n"], row["P"], "o-", ms=3, color=c, lw=0.8, label=f"z = {z:.3g}")
        if "P_linear_realised" in row:
            ax.loglog(row["n"], row["P_linear_realised"], "--", color=c, lw=0.8)
    ax.set_xlabel("|n| = L_box / lambda")
    ax.set_ylabel("P(|n|) = <|delta_n|^2>")
    ax.set_ylim(bottom=1e-14)
    ax.legend(fontsize=8, title="measured (CIC); dashed: linear, D = a (this realisation)", title_fontsize=7)
    ax.set_title(f"{scene.name}: {species} power spectrum", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def growth(rows: list[dict[str, Any]], a_from: float, a_to: float, n_max: int = 4) -> dict[str, Any]:
    """P(n, a_to) / P(n, a_from) / (a_to/a_from)^2 - 1 for the shells n <= n_max."""
    r1 = min(rows, key=lambda r: abs(r["a"] - a_from))
    r2 = min(rows, key=lambda r: abs(r["a"] - a_to))
    ratio = [(r2["P"][i] / r1["P"][i]) / (r2["a"] / r1["a"]) ** 2 - 1.0 for i in range(n_max)]
    return {"a_from": r1["a"], "a_to": r2["a"], "n": list(range(1, n_max + 1)), "deviation": ratio,
            "max_abs_deviation": float(np.max(np.abs(ratio)))}


def lpt_growth(scene: Scene, snaps: list[Any], a_from: float, a_to: float, n_max: int = 4) -> dict[str, Any]:
    """The DM's shell growth P(n, a_to)/P(n, a_from) against that of the same particles of
    the same realisation by 2LPT (hdm2d.lpt2_positions), minus 1, for n <= n_max: the
    engine's gravity judged with the mode coupling that makes the HDM peak's shells depart
    from D = a (docs/hdm2d.md: |n| = 3 of seed 1 is 11.8 % below D^2, 2LPT 12.4 %)."""
    s1 = min(snaps, key=lambda s: abs(float(s.time) - a_from))
    s2 = min(snaps, key=lambda s: abs(float(s.time) - a_to))
    n_mesh = int(scene["pm"]["n_mesh"])
    ratios = []
    for snap in (s1, s2):
        x = np.asarray(snap.dm["Coordinates"])[:, : snap.ndim]
        ids = np.asarray(snap.dm["ParticleIDs"]).astype(np.int64)
        m = np.asarray(snap.dm["Masses"])
        P = hdm2d.power_spectrum(x, m, n_mesh, n_max)[1]
        P2 = hdm2d.power_spectrum(hdm2d.lpt2_positions(scene, ids, float(snap.time)), m, n_mesh, n_max)[1]
        ratios.append((P, P2))
    dev = (ratios[1][0] / ratios[0][0]) / (ratios[1][1] / ratios[0][1]) - 1.0
    lpt = (ratios[1][1] / ratios[0][1]) / (float(s2.time) / float(s1.time)) ** 2 - 1.0
    return {"a_from": float(s1.time), "a_to": float(s2.time), "n": list(range(1, n_max + 1)),
            "deviation_from_2lpt": dev.tolist(), "2lpt_deviation_from_linear": lpt.tolist(),
            "max_abs_deviation": float(np.max(np.abs(dev)))}


def analyse(out: Path, snapshots: list[Path] | None = None, name: str | None = None) -> dict[str, Any]:
    """Every figure and the numbers JSON of an HDM run in `out` (its snap_NNN.h5)."""
    snapshots = snapshots or sorted(out.glob("*_[0-9][0-9][0-9].h5"))
    if not snapshots:
        from .. import AsphError
        raise AsphError(f"no snapshots in {out}")
    snaps = [_read(p) for p in snapshots]
    scene = Scene.from_text(snaps[-1].scene_text)
    name = name or scene.name
    last = snaps[-1]
    a = float(last.time)
    T = hdm2d.temperature_paper(scene, np.asarray(last.gas["InternalEnergy"]), a)
    m = np.asarray(last.gas["Masses"])
    numbers: dict[str, Any] = {"scene": scene.name, "a": a, "z": 1 / a - 1,
                               "physics": scene.active_physics(),
                               "temperature_unit_K": hdm2d.T_UNIT_K,
                               "temperature_histogram": hdm2d.temperature_histogram(T, m)}
    if a == 1.0:
        numbers["preheating"] = hdm2d.preheating(scene, np.asarray(last.gas["InternalEnergy"]),
                                                 np.asarray(last.gas["Density"]), m)
    from ..ic.gaussian_field import describe
    numbers["field"] = describe(scene)
    pan = hdm2d.find_pancake(np.asarray(last.gas["Coordinates"]), T)
    figs = {"fig3": fig3(scene, last, T, pan, out / f"{name}_fig3.png")}
    if pan is not None:
        figs["fig4"] = fig4(scene, last, T, pan, out / f"{name}_fig4.png")
        family = hdm2d.reference_family(float(scene["cosmology"]["omega_b"]))
        cut = line_cut(scene, last, T, pan, family)
        if cut is not None:
            numbers["line_cut"] = cut[0]
            figs["fig5"] = fig5(scene, cut, family, a, out / f"{name}_fig5.png")
        else:
            numbers["line_cut"] = {"pancake": pan.as_dict(), "fit": None}
    rows = power_table(scene, [s for s in snaps if any(abs(1 / s.time - 1 - z) < 1e-6 for z in POWER_Z)] or snaps)
    figs["power"] = power_figure(scene, rows, out / f"{name}_power.png")
    numbers["power_growth_z24_z4"] = growth(rows, 1 / 25, 1 / 5)
    numbers["power_growth_z24_z9"] = growth(rows, 1 / 25, 1 / 10)
    if scene["scene"]["ic"] == "gaussian_field" and last.dm:
        numbers["power_growth_vs_2lpt_z24_z4"] = lpt_growth(scene, snaps, 1 / 25, 1 / 5)
    numbers["layzer_irvine"] = layzer_irvine(scene, snaps)
    numbers["health"] = [health(scene, s) for s in snaps]
    numbers["figures"] = {k: str(v) for k, v in figs.items()}
    path = out / f"{name}_numbers.json"
    path.write_text(json.dumps(numbers, indent=2, default=float))
    if "line_cut" in numbers and numbers["line_cut"].get("fit"):
        lc = numbers["line_cut"]
        print(f"asph: pancake at {lc['central_plane_point']}, normal {lc['pancake']['normal']}; fit: "
              + ", ".join(f"{k} {v:.4g}" for k, v in lc["fit"].items()))
    return {"numbers": path, **figs}


def figures(scene: Scene, snapshots: list[Path], out: Path) -> Path | None:
    """What `asph run` draws for ic = 'gaussian_field' in 2D."""
    if scene.ndim != 2 or not snapshots or scene["physics"]["hydro"] == "none":
        return None
    return analyse(out, snapshots, scene.name)["fig3"]


def power_command(snapshot: Path, species: str, mesh: int, top: int, out: Path | None) -> int:
    """`asph power SNAPSHOT`: print the shells and draw <snapshot>_power.png."""
    from .. import AsphError
    if not snapshot.is_file():
        raise AsphError(f"snapshot '{snapshot}' does not exist")
    snap = _read(snapshot)
    scene = Scene.from_text(snap.scene_text)
    if species in ("dm",) and not snap.dm:
        raise AsphError(f"{snapshot}: no dark matter (try --species gas)")
    if species == "gas" and not snap.gas:
        raise AsphError(f"{snapshot}: no gas (try --species dm)")
    rows = power_table(scene, [snap], species, mesh, top)
    r = rows[0]
    print(f"{snapshot}: a = {r['a']:.4g} (z = {1 / r['a'] - 1:.3g}), {species}, mesh {mesh or scene['pm']['n_mesh']}")
    lin = "P_linear_realised" in r
    print(f"{'|n|':>4} {'modes':>6} {'P':>12}" + (f" {'P_linear':>12} {'ratio':>8}" if lin else ""))
    for i, n in enumerate(r["n"]):
        line = f"{n:4d} {r['modes'][i]:6d} {r['P'][i]:12.4e}"
        if lin:
            pl = r["P_linear_realised"][i]
            line += f" {pl:12.4e} {r['P'][i] / pl if pl > 0 else float('nan'):8.3f}"
        print(line)
    path = power_figure(scene, rows, out or snapshot.with_name(snapshot.stem + "_power.png"), species)
    print(f"asph: figure: {path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m asph.figures.hdm2d",
                                 description="Figs. 3-5, the power spectrum and the numbers JSON of an HDM run")
    ap.add_argument("out", type=Path, help="the run's output directory (its snap_NNN.h5)")
    args = ap.parse_args(argv)
    for k, v in analyse(args.out).items():
        print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
