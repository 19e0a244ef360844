"""`asph study` without running the engine: the Pareto front, the power-law fits and
`--predict` on synthetic points (known exponents), the summary sentence, and the errors of
a malformed study file, an unknown key to vary and a reference that does not fit the scene
(all raised before any run starts)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from asph import SceneError
from asph import study as st
from asph.cli import main

from conftest import RUNS


# ------------------------------------------------------------------------------ Pareto front
def test_pareto_front_of_synthetic_points() -> None:
    # (time, error): b is beaten by a (faster and more accurate); d by c in time at equal error
    pts = {"a": (1.0, 0.10), "b": (2.0, 0.20), "c": (3.0, 0.05), "d": (4.0, 0.05), "e": (10.0, 0.01),
           "f": (0.5, 0.50)}
    flags = dict(zip(pts, st.pareto(list(pts.values()))))
    assert flags == {"a": True, "b": False, "c": True, "d": False, "e": True, "f": True}


def test_mark_pareto_skips_failed_runs() -> None:
    table = [{"status": "ok", "wall_s": 1.0, "L1_rho": 0.1}, {"status": "failed", "error": "x"},
             {"status": "ok", "wall_s": 2.0, "L1_rho": 0.2}, {"status": "ok", "wall_s": 0.5, "L1_rho": float("nan")}]
    st.mark_pareto(table, "L1_rho")
    assert [r["pareto"] for r in table] == [True, False, False, False]


# ------------------------------------------------------------------------------ fits
def synthetic_table(noise: float = 0.0) -> list[dict]:
    """Two methods with exact power laws: 'fast' error 2 N^-0.5, time 1e-6 N^1 and
    'good' error 8 N^-1, time 1e-7 N^2 (N = 100 ... 3200), optionally with log-normal noise."""
    rng = np.random.default_rng(7)
    rows = []
    for variant, (ce, p, ct, q) in {"fast": (2.0, 0.5, 1e-6, 1.0), "good": (8.0, 1.0, 1e-7, 2.0)}.items():
        for n in (100, 200, 400, 800, 1600, 3200):
            jitter = np.exp(noise * rng.standard_normal(2))
            rows.append({"variant": variant, "size": n, "n_gas": n, "status": "ok",
                         "L1_rho": ce * n**-p * jitter[0], "wall_s": ct * n**q * jitter[1]})
    return rows


def test_fits_recover_the_exponents_and_the_halving_cost() -> None:
    fitted = {f.variant: f for f in st.fits(synthetic_table(), "L1_rho")}
    fast, good = fitted["fast"], fitted["good"]
    assert fast.p == pytest.approx(0.5, rel=1e-12) and fast.q == pytest.approx(1.0, rel=1e-12)
    assert good.p == pytest.approx(1.0, rel=1e-12) and good.q == pytest.approx(2.0, rel=1e-12)
    # half the error: N x 2^(1/p), time x 2^(q/p): fast 2^2 = 4, good 2^2 = 4 as well
    assert fast.halving_cost == pytest.approx(4.0) and good.halving_cost == pytest.approx(4.0)
    # error 0.02: fast N = (2/0.02)^2 = 1e4 -> 1e-2 s; good N = 400 -> 1.6e-2 s
    n, t = fast.time_for(0.02)
    assert n == pytest.approx(1e4) and t == pytest.approx(1e-2)
    n, t = good.time_for(0.02)
    assert n == pytest.approx(400.0) and t == pytest.approx(1.6e-2)
    sentence = st.summary_sentence([good, fast], "L1_rho", 0.02)
    assert sentence == ("for L1 rho = 0.02, good needs 0.016 s (N = 400) and fast needs 0.01 s "
                        "(extrapolated: N = 1e+04); each halving of the error costs good 4x and fast 4x the time")


def test_fit_error_bars_grow_away_from_the_data() -> None:
    fitted = {f.variant: f for f in st.fits(synthetic_table(noise=0.1), "L1_rho")}
    f = fitted["good"]
    assert f.p == pytest.approx(1.0, abs=0.15)          # measured 1.03 with seed 7
    assert 0 < f.error.slope_error < 0.15
    _, inside = f.error(800.0)
    _, outside = f.error(1e5)
    assert 1.0 < inside < outside


def test_fit_from_and_failed_runs_leave_points_out() -> None:
    table = synthetic_table()
    table[6] |= {"status": "failed", "L1_rho": None}           # good, N = 100
    fitted = {f.variant: f for f in st.fits(table, "L1_rho", fit_from=400)}
    assert fitted["good"].error.n == 4 and fitted["fast"].error.n == 4
    assert math.isnan(st.PowerLaw.fit([1, 2], [1, 2]).slope_error)   # two points: no error bar
    with pytest.raises(ValueError):
        st.PowerLaw.fit([3, 3], [1, 2])


def test_predict_on_synthetic_data() -> None:
    fitted = st.fits(synthetic_table(), "L1_rho")
    pred = {p["variant"]: p for p in st.predict(fitted, 6400)}
    assert pred["good"]["error"] == pytest.approx(8.0 / 6400) and pred["good"]["wall_s"] == pytest.approx(1e-7 * 6400**2)
    assert pred["fast"]["error"] == pytest.approx(2.0 / 80.0) and pred["fast"]["wall_s"] == pytest.approx(6.4e-3)
    assert pred["good"]["extrapolated"] and not st.predict(fitted, 1000)[0]["extrapolated"]
    assert pred["good"]["error_factor"] == pytest.approx(1.0)   # exact power laws: no scatter
    # a 2D size key: N = size^2 (the fitted runs tell the dimension)
    two_d = [r | {"size": 10 * 2**k, "n_gas": (10 * 2**k) ** 2} for k, r in enumerate(synthetic_table()[:6])]
    f = st.fits(two_d, "L1_rho")[0]
    assert f.n_for_size(640.0) == pytest.approx(640.0**2, rel=1e-12)


# ------------------------------------------------------------------------------ bad input
def write(tmp_path: Path, text: str, name: str = "s.nml") -> Path:
    path = tmp_path / name
    path.write_text(text.replace(" / ", " /\n").replace("SCENE", str(RUNS / "sod1d.nml")))
    return path


GOOD = ("&study name = 't', scene = 'SCENE', reference = 'riemann' / "
        "&vary key = 'method', values = 'sph', 'asph' / &vary key = 'shocktube.n_left', values = 16, 24 /")


def test_a_good_study_reads(tmp_path: Path) -> None:
    s = st.read_study(write(tmp_path, GOOD))
    assert [m.label for m in s.members] == ["sph N=16", "sph N=24", "asph N=16", "asph N=24"]
    assert s.members[2].scene["physics"]["hydro"] == "asph" and s.members[1].scene["shocktube"]["n_left"] == 24
    assert s.metric == "L1_rho" and s.size_key == "shocktube.n_left"


@pytest.mark.parametrize("text, message", [
    ("&study name = (1,\n", "not a valid namelist"),
    ("&study name = 't', scene = 'SCENE' / &vary key = 'method', values = 'sph' /", "&study needs 'reference'"),
    (GOOD.replace("&vary key = 'method'", "&vray key = 'method'"), "unknown group &vray (did you mean 'vary'?)"),
    (GOOD.replace("shocktube.n_left", "shocktube.n_lft"), "unknown key 'n_lft' in &shocktube (did you mean 'n_left'?)"),
    (GOOD.replace("shocktube.n_left", "shoktube.n_left"), "unknown group &shoktube"),
    (GOOD.replace("'sph', 'asph'", "'sph', 'aspg'"), "method 'aspg' is neither built in"),
    (GOOD.replace("values = 16, 24", "values = 16, -8"), "n_left must be >= 1"),
    (GOOD.replace("'riemann'", "'exact'"), "reference = 'exact' is not one of"),
    (GOOD.replace("'riemann'", "'pancake1d'"), "reference = 'pancake1d' does not fit run 'sph N=16': "
                                               "ic = 'shocktube', the reference needs 'zeldovich'"),
    (GOOD.replace("'riemann' /", "'riemann', metric = 'l1_logT_shocked' /"), "not an error of reference = 'riemann'"),
    (GOOD.replace("'riemann' /", "'riemann', combine = 'listed' /").replace("16, 24", "16, 24, 32"),
     "needs the same number of values"),
    (GOOD.replace("SCENE", "missing.nml"), "does not exist"),
    (GOOD.replace("name = 't'", "name = '../t'"), "letters, digits"),
])
def test_bad_studies_are_refused_before_any_run(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(SceneError) as exc:
        st.read_study(write(tmp_path, text))
    assert message in str(exc.value)


def test_a_reference_that_does_not_fit_a_varied_run(tmp_path: Path) -> None:
    # the pancake reference solves Paper I's cosmology: varying omega_b leaves it
    text = (f"&study name = 'p', scene = '{RUNS / 'pancake1d.nml'}', reference = 'pancake1d' / "
            "&vary key = 'cosmology.omega_b', values = 0.5, 0.4 / &vary key = 'cosmology.omega_dm', values = 0.5, 0.6,"
            " with = 'cosmology.omega_b' /")
    with pytest.raises(SceneError, match="does not fit run 'omega_b=0.4, omega_dm=0.6': omega_b = 0.4"):
        st.read_study(write(tmp_path, text))
    text = text.replace("'pancake1d' /", "'finest' /").replace("0.5, 0.4", "0.5").replace("0.5, 0.6", "0.5")
    with pytest.raises(SceneError, match="'finest' needs at least two sizes"):
        st.read_study(write(tmp_path, text))


def test_the_command_line_exits_2_and_writes_nothing(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = write(tmp_path, GOOD.replace("shocktube.n_left", "shocktube.nleft"))
    out = tmp_path / "out"
    assert main(["study", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("asph: error: study ") and "unknown key 'nleft' in &shocktube" in err
    assert not out.exists()
    # the old &study group of a scene points to study files
    scene = tmp_path / "old.nml"
    scene.write_text("&scene name = 'x' /\n&study methods = 'sph' /\n")
    assert main(["check", str(scene)]) == 2
    assert "asph study" in capsys.readouterr().err
    # --predict needs results
    assert main(["study", str(write(tmp_path, GOOD)), "--out", str(out), "--predict", "64"]) == 2
    assert "run `asph study" in capsys.readouterr().err


def test_shipped_studies_read() -> None:
    for path in sorted((RUNS / "studies").glob("*.nml")):
        s = st.read_study(path)
        assert len(s.members) >= 3, path


def test_with_ties_a_key_to_the_size_and_listed_pairs_values(tmp_path: Path) -> None:
    s = st.read_study(RUNS / "studies" / "pancake2d.nml")
    assert [(m.variant, m.size, m.scene["pm"]["n_mesh"]) for m in s.members] == [
        ("sph", 32, 64), ("sph", 64, 128), ("asph", 32, 64), ("asph", 64, 128)]
    text = GOOD.replace("'riemann' /", "'riemann', combine = 'listed' /").replace("'sph', 'asph'", "'sph', 'asph'")
    s = st.read_study(write(tmp_path, text))
    assert [m.label for m in s.members] == ["sph N=16", "asph N=24"]
    # a varied key after the method overrides the method's own setting; the variant names it
    text = GOOD.replace("/ &vary key = 'shocktube", "/ &vary key = 'physics.viscosity', values = 'none' / "
                        "&vary key = 'shocktube")
    s = st.read_study(write(tmp_path, text))
    assert s.members[0].variant == "sph, viscosity=none" and s.members[0].scene["physics"]["viscosity"] == "none"
    bad = GOOD.replace("values = 16, 24 /", "values = 16, 24 / &vary key = 'time.cfl', values = 0.2, with = 'x.y' /")
    with pytest.raises(SceneError, match="with = 'x.y': that must be another"):
        st.read_study(write(tmp_path, bad))
