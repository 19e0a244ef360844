"""Figures over several runs of the 1D pancake (Paper I's Fig. 1; `asph study` draws it
for a study of runs/pancake1d.nml) against its reference (asph.reference.profiles), and its
error table.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..scene import Scene  # noqa: E402

def pancake1d_figure(scene: Scene, curves: list[dict[str, Any]], a: float, path: Path, ref: Any = None) -> Path:
    """Paper I's Fig. 1: gas temperature and density against distance from the central
    plane at scale factor a, one curve per run (dicts with label, method, shade in (0, 1],
    optionally colour, and the gas arrays x (first coordinate), u, rho), against the
    reference Profile."""
    a_c = float(scene["zeldovich"]["a_c"])
    fig, (ax_t, ax_r) = plt.subplots(2, 1, figsize=(7.5, 9), sharex=True)
    xc = float(scene["zeldovich"]["centre"][0])
    colours = {"asph": "C0", "sph": "C3"}
    for k, c in enumerate(curves):
        d = np.abs(np.asarray(c["x"]) - xc)
        d = np.minimum(d, 1.0 - d)
        temp = (scene["hydro"]["gamma"] - 1.0) * np.asarray(c["u"])
        rho = np.asarray(c["rho"]) / float(scene["cosmology"]["omega_b"])
        order = np.argsort(d)
        colour = c.get("colour") or colours.get(c["method"], f"C{k % 10}")
        style = dict(color=colour, alpha=c.get("shade", 1.0), ms=3, lw=0.8)
        ax_t.loglog(d[order], temp[order], ".-", label=c["label"], **style)
        ax_r.loglog(d[order], rho[order], ".-", **style)
    if ref is not None:
        zones = ref.meta.get("n_gas", "")
        ax_t.loglog(ref.x, ref.T, "k-", lw=1.5, label=f"reference (Lagrangian{f', {zones} zones' if zones else ''})")
        ax_r.loglog(ref.x, ref.rho, "k-", lw=1.5)
        for ax in (ax_t, ax_r):
            ax.axvline(ref.shock_x, color="0.6", ls=":", lw=1)
    ax_t.set_ylabel("T_code = P~/rho~  [(H0 lambda)^2]")
    ax_r.set_ylabel("rho_gas / mean")
    ax_r.set_xlabel("distance from the central plane  |x - x_c| / lambda")
    ax_t.set_xlim(1e-4, 0.5)
    ax_t.set_ylim(1e-9, 1e-2)
    ax_t.legend(fontsize=7, loc="lower left", ncol=2)
    ax_t.set_title(f"{scene.name}: gas at a/a_c = {a / a_c:.3g} (Paper I, Fig. 1)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def print_pancake_errors(errors: dict[str, dict[str, float]]) -> None:
    """Both views of the error (asph.analysis.PancakeError): per particle (equal masses:
    mass-weighted) at the Lagrangian coordinate, and Paper I's Fig. 1 view (log-uniform in
    distance from LOG_VIEW_DMIN to the reference shock)."""
    from ..analysis import LOG_VIEW_DMIN
    print(f"{'run':12} {'L1 logT':>8} {'L1 logrho':>9} {'L1 logT':>8} {'L1 logT':>8} {'L1 logrho':>9} {'x_s':>8} "
          f"{'x_s err':>8} {'preheated':>9} {'engine s':>8}")
    print(f"{'':12} {'shocked':>8} {'shocked':>9} {'preshock':>8} {'log d':>8} {'log d':>9} {'':>8} {'[h]':>8}")
    for label, e in errors.items():
        print(f"{label:12} {e['l1_logT_shocked']:8.3f} {e['l1_logrho_shocked']:9.3f} {e['l1_logT_preshock']:8.3f} "
              f"{e['l1_logT_log']:8.3f} {e['l1_logrho_log']:9.3f} "
              f"{e['shock_x']:8.4f} {e['shock_error_h']:+8.2f} {e['preheated']:9d} {e['wall_s']:8.2f}")
    print(f"(shocked/preshock: mean over particles (mass-weighted) at their Lagrangian q; log d: Paper I's Fig. 1 "
          f"view, log-uniform in |x - x_c| from {LOG_VIEW_DMIN:g} lambda to the reference shock)")
