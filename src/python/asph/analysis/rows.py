"""Row-by-row view of a plane-wave pancake on a lattice (issue 15): which Lagrangian rows
(lattice rows parallel to the pancake) are shocked, when their switch fires, and their
entropy.

A lattice site q = (j + 1/2)/N (unit box) and an integer wave vector n give
N q.n = j.n + n.1/2, an integer plus a constant for every site: the rows parallel to the
pancake are the sets of equal q.n mod 1 (the same phase of the periodic wave), spaced
1/(N |n|) along the normal.  Every particle of a row has the same Lagrangian distance q_n from the central
plane, so a planar flow keeps a row uniform; the rows are what a 1D code's sheets are.  On
a glass there are no rows (`row_index` refuses it).

Entropy A = T / rho^(2/3) (T and rho as asph.analysis.pancake2d's Folded: in the
reference's units), whose jump is the shock's and which is conserved elsewhere.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene import Scene
from .errors import lattice_positions

GAMMA = 5.0 / 3.0


def row_index(scene: Scene, ids: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
    """Row r (integer) of each particle: particles with the same q.n mod 1 (to 1e-9), i.e.
    the same phase of the wave, numbered by that phase.  On the cubic lattice
    r = round(N q.n - n.1/2) mod N.  `q`: the unperturbed positions of the ids (default
    asph.ic.cosmological's, via lattice_positions)."""
    z = scene[scene["scene"]["ic"]]
    n = np.asarray(z["wavevector"][: scene.ndim], dtype=float)
    if q is None:
        if z.get("lattice", "cubic") == "glass":
            raise ValueError("a glass has no lattice rows")
        q = lattice_positions(scene, ids)
    phase = np.mod(np.asarray(q) @ n, 1.0)
    key = np.rint(phase * 1e9).astype(np.int64) % 1_000_000_000
    _, r = np.unique(key, return_inverse=True)
    return r.astype(np.int64)


@dataclass
class RowTable:
    """Per row (sorted by |q_n| from the central plane, both sides): its row index, side
    (+1/-1), |q_n|/lambda_p, particle count, mean log10 A, log10 T, log10 rho, the spread of
    log10 A within the row (max - min), and the fraction of the row whose switch is on."""

    row: np.ndarray
    side: np.ndarray
    q: np.ndarray
    count: np.ndarray
    log_a: np.ndarray
    log_t: np.ndarray
    log_rho: np.ndarray
    spread: np.ndarray
    switch_on: np.ndarray
    s: np.ndarray | None = None   # mean |s|/lambda_p (the row's distance from the central plane), if given


def row_table(rows: np.ndarray, q: np.ndarray, T: np.ndarray, rho: np.ndarray,
              viscosity_on: np.ndarray | None = None, s: np.ndarray | None = None) -> RowTable:
    """Row means of a folded state's particles (q = signed q_n/lambda_p, T, rho, s as Folded)."""
    keys, inv = np.unique(rows, return_inverse=True)
    count = np.bincount(inv)
    la = np.log10(T) - (2.0 / 3.0) * np.log10(rho)

    def mean(v: np.ndarray) -> np.ndarray:
        return np.bincount(inv, weights=v) / count

    lo = np.full(keys.size, np.inf)
    hi = np.full(keys.size, -np.inf)
    np.minimum.at(lo, inv, la)
    np.maximum.at(hi, inv, la)
    von = mean((np.asarray(viscosity_on) > 0).astype(float)) if viscosity_on is not None else np.zeros(keys.size)
    qm = mean(q)
    order = np.argsort(np.abs(qm), kind="stable")
    return RowTable(row=keys[order], side=np.sign(qm[order]).astype(int), q=np.abs(qm[order]),
                    count=count[order], log_a=mean(la)[order], log_t=mean(np.log10(T))[order],
                    log_rho=mean(np.log10(rho))[order], spread=(hi - lo)[order], switch_on=von[order],
                    s=None if s is None else mean(np.abs(s))[order])


def overtaken(table: RowTable, q_min: float, q_max: float) -> int:
    """Rows over q_min < |q_n| < q_max (each side) that lie closer to the central plane than
    the row Lagrangian-inside them: a row has passed through the one ahead of it (a 1D flow
    keeps the order of its sheets).  Needs the table's s."""
    if table.s is None:
        raise ValueError("row_table was made without s")
    count = 0
    for side in (-1, 1):
        sel = (table.side == side) & (table.q > q_min) & (table.q < q_max)
        d = table.s[sel][np.argsort(table.q[sel])]
        count += int(np.sum(np.diff(d) < 0.0))
    return count


def neighbour_scatter(table: RowTable, q_min: float, q_max: float,
                      ref_log_a: np.ndarray | None = None) -> dict[str, float]:
    """Row-to-row scatter of the entropy over q_min < |q_n| < q_max, rows adjacent in
    Lagrangian distance on the same side.  With `ref_log_a` (log10 A of the reference at
    each row's |q_n|) on the residual log10 A - ref, so that the profile's own gradient
    (~0.25 dex per row at 32^2) does not count: median and mean |difference| of neighbouring
    rows' residuals, and the mean |residual - mean of its two neighbours'| (the alternation)."""
    out = {}
    diffs, dev = [], []
    la = table.log_a - (0.0 if ref_log_a is None else np.asarray(ref_log_a))
    for side in (-1, 1):
        sel = (table.side == side) & (table.q > q_min) & (table.q < q_max)
        a = la[sel][np.argsort(table.q[sel])]
        if a.size >= 2:
            diffs.append(np.abs(np.diff(a)))
        if a.size >= 3:
            dev.append(np.abs(a[1:-1] - 0.5 * (a[:-2] + a[2:])))
    d = np.concatenate(diffs) if diffs else np.array([np.nan])
    e = np.concatenate(dev) if dev else np.array([np.nan])
    out["median"] = float(np.median(d))
    out["mean"] = float(np.mean(d))
    out["alternation"] = float(np.mean(e))
    return out


class SwitchLog:
    """Per row, the first time at which at least half the row's particles have the switch
    on, and the first time the row's mean entropy exceeds its initial value by `jump` dex
    (the row's entry into the shock, whatever the switch does).  Feed it states in time
    order with `record`."""

    def __init__(self, rows: np.ndarray, jump: float = 0.1) -> None:
        self.keys, self.inv = np.unique(rows, return_inverse=True)
        self.count = np.bincount(self.inv)
        self.switch_time = np.full(self.keys.size, np.nan)
        self.shock_time = np.full(self.keys.size, np.nan)
        self.a0: np.ndarray | None = None
        self.jump = jump

    def record(self, t: float, T: np.ndarray, rho: np.ndarray, viscosity_on: np.ndarray) -> None:
        la = np.bincount(self.inv, weights=np.log10(T) - (2.0 / 3.0) * np.log10(rho)) / self.count
        if self.a0 is None:
            self.a0 = la
        on = np.bincount(self.inv, weights=(np.asarray(viscosity_on) > 0).astype(float)) / self.count
        new = np.isnan(self.switch_time) & (on >= 0.5)
        self.switch_time[new] = t
        hot = np.isnan(self.shock_time) & (la - self.a0 > self.jump)
        self.shock_time[hot] = t
