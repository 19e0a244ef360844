"""The PM force error against separation (issue 4's figure), from the same measurement
as tests/unit/test_pm.py::test_pair_force_accuracy (one unit source, massless test
particles; the exact periodic force is the test's independent image/Ewald sum), for CIC
(solid) and TSC (dashed) with both gradients; prints the rms error beyond 2, 4 and 8 cells:

    .venv/bin/python tools/pm_force_figure.py [docs/pm-force-error.png]
"""
from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "unit"))
import test_pm  # noqa: E402

BINS = [(a, a + 0.5) for a in np.arange(0.5, 6.0, 0.5)] + [(6.0, 8.0), (8.0, 12.0)]


def errors(ndim: int, n: int, order: int, assignment: str) -> dict:
    return test_pm.pair_force_errors(ndim, n, order, nsource=6 if ndim == 2 else 4, assignment=assignment)


def rms_beyond(table: dict, r0: float) -> float:
    """rms over all test points with separation >= r0 cells (up to 12), from the bins."""
    sel = [(rms, count) for (a, b), (_, rms, count) in table.items() if a >= r0 and b <= 12.0]
    return float(np.sqrt(sum(r * r * c for r, c in sel) / sum(c for _, c in sel)))


def main(path: str) -> None:
    test_pm.SEP_BINS[:] = BINS
    fig, ax = plt.subplots(figsize=(7, 4.5))
    centres = [0.5 * (a + b) for a, b in BINS]
    for ndim, n, marker in ((2, 64, "o"), (3, 32, "s")):
        for order in (4, 2):
            for assignment, line in (("cic", "-"), ("tsc", "--")):
                table = errors(ndim, n, order, assignment)
                rms = [table[b][1] for b in BINS]
                ax.semilogy(centres, rms, marker + line, ms=4, alpha=1.0 if order == 4 else 0.5,
                            color=f"C{2 * (ndim - 2) + (assignment == 'tsc')}",
                            label=f"{ndim}D, N = {n}, {assignment.upper()}, {order}-point gradient")
                beyond = ", ".join(f">= {r0:g}: {rms_beyond(table, r0):.4f}" for r0 in (2.0, 4.0, 8.0))
                print(f"{ndim}D N = {n} {assignment} {order}-point: rms beyond [cells] {beyond}")
    for ndim, tol in test_pm.RMS_TOL.items():
        for (a, b), value in tol.items():
            ax.hlines(value, a, b, colors="C0" if ndim == 2 else "C2", linestyles=":", lw=1)
    ax.set_xlabel("separation [cells]")
    ax.set_ylabel("rms |F - F_exact| / |F_exact|")
    ax.set_title("PM pair force against the exact periodic force (dotted: the test's bounds)", fontsize=10)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"wrote {path}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else str(ROOT / "docs" / "pm-force-error.png"))
