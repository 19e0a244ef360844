"""`asph study` end to end on a tiny study (SPH and ASPH x two resolutions of the 1D Sod tube,
a few steps): each run in its own process, errors against the exact Riemann solution, the
outputs, the cache (a second run does nothing; a changed value reruns only that run), and a
failing run recorded while the study goes on."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from asph import study as st
from asph.analysis import along_normal, shocktube_l1
from asph.driver import Run

from conftest import RUNS

T = 0.01
TINY = (f"&study name = 'tiny', scene = '{RUNS / 'sod1d.nml'}', reference = 'riemann', target = 0.05, "
        f"set = 'time.outputs={T}', 'time.t_end={T}' / "
        "&vary key = 'method', values = 'sph', 'asph' / &vary key = 'shocktube.n_left', values = 64, 128 /")


def study_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "tiny.nml"
    path.write_text(text.replace(" / ", " /\n"))
    return path


@pytest.mark.slow
def test_tiny_study_runs_caches_and_records_failures(tmp_path: Path) -> None:
    out, cache = tmp_path / "out", tmp_path / "cache"
    study = st.read_study(study_file(tmp_path, TINY))
    table = st.run_study(study, out, cache, progress=False)
    paths = st.write_outputs(study, table, out, cache)
    assert [r["run"] for r in table] == ["sph N=64", "sph N=128", "asph N=64", "asph N=128"]
    assert all(r["status"] == "ok" and not r["cached"] for r in table)
    for r, m in zip(table, study.members):
        # a real comparison with the exact solution: the same number from this process
        run = Run(m.scene)
        res = run.evolve(None, progress=False, figure=False)
        s, vs = along_normal(m.scene, res.final_gas.x, res.final_gas.v)
        direct = shocktube_l1(m.scene, s, res.final_gas.rho, vs, res.final_gas.pressure, run.sim.time)
        run.close()
        assert r["L1_rho"] == pytest.approx(direct.rho, rel=1e-12)
        assert 0.0 < r["L1_rho"] < 0.1                  # measured 0.02-0.04 at t = 0.01
        assert r["t_final"] == pytest.approx(T)
        assert r["n_gas"] == m.size * 9 // 8 and r["particle_updates"] == r["n_gas"] * r["steps"] > 0
        assert r["wall_s"] > 0 and r["cpu_s"] > 0 and r["startup_s"] > 0 and r["peak_mem_mib"] > 10
        assert r["neighbour_builds"] >= 1 and r["code_version"].startswith("0.") and r["machine"]
    assert any(r["pareto"] for r in table)
    # the outputs: CSV with every column, the Markdown table with the sentence, the figure
    rows = list(csv.DictReader(open(paths["csv"])))
    assert len(rows) == 4 and list(rows[0]) == st.columns(study)
    assert rows[0]["reference"] == st.REFERENCES["riemann"]
    md = paths["markdown"].read_text()
    assert "each halving of the error costs sph" in md and "| asph N=128 |" in md
    assert paths["figure"].stat().st_size > 10_000
    # the cache: the same study again runs nothing
    again = st.run_study(study, out, cache, progress=False)
    assert all(r["cached"] for r in again)
    assert [r["L1_rho"] for r in again] == [r["L1_rho"] for r in table]
    # the same runs listed, one size changed and one run that fails (max_steps = 1):
    # only those two run, the failure is recorded and the others come from the cache
    listed = TINY.replace("target = 0.05,", "target = 0.05, combine = 'listed',").replace(
        "values = 'sph', 'asph' /", "values = 'sph', 'sph', 'asph', 'asph', 'broken' /").replace(
        "values = 64, 128 /", "values = 64, 128, 64, 96, 64 /") + \
        " &method name = 'broken', set = 'time.max_steps=1' /"
    study2 = st.read_study(study_file(tmp_path, listed))
    table2 = st.run_study(study2, out, cache, progress=False)
    assert [(r["run"], r["cached"]) for r in table2] == [
        ("sph N=64", True), ("sph N=128", True), ("asph N=64", True), ("asph N=96", False), ("broken N=64", False)]
    assert table2[3]["status"] == "ok" and table2[4]["status"] == "failed"
    assert "max_steps" in table2[4]["error"] or "steps" in table2[4]["error"]
    st.write_outputs(study2, table2, out, cache)
    saved = json.loads((out / "study.json").read_text())
    assert saved["rows"][4]["status"] == "failed"
    assert np.isfinite(saved["rows"][3]["L1_rho"])


def test_too_few_particles_is_refused_before_any_run(tmp_path: Path) -> None:
    # n_left = 16: the kernel reaches half the box; the engine says so when the run is set up,
    # which the study does for every run before the first one starts
    from asph import FortranError
    study = st.read_study(study_file(tmp_path, TINY.replace("values = 64, 128 /", "values = 64, 16 /")))
    with pytest.raises(FortranError, match="run 'sph N=16': .*too few particles for the kernel") as exc:
        st.run_study(study, tmp_path / "out", tmp_path / "cache", progress=False)
    assert exc.value.is_input_error
    assert not list((tmp_path / "cache").glob("*.json")) and not (tmp_path / "out").exists()


@pytest.mark.slow
def test_finest_reference_is_the_finest_run_and_says_so(tmp_path: Path) -> None:
    # SPH at n_left = 64 against SPH at 128: the same code judging itself, labelled as such
    text = TINY.replace("'riemann',", "'finest',").replace("values = 'sph', 'asph' /", "values = 'sph' /")
    study = st.read_study(study_file(tmp_path, text))
    table = st.run_study(study, tmp_path / "out", tmp_path / "cache", progress=False)
    paths = st.write_outputs(study, table, tmp_path / "out", tmp_path / "cache")
    coarse, fine = table
    assert fine["error"] == "the reference (finest run)" and np.isnan(fine["L1_logrho"])
    assert "finest run of the study, sph N=128" in coarse["reference"] and "NOT an independent" in coarse["reference"]
    # the direct comparison: log rho of the coarse run against the fine one's at the same x
    with np.load(tmp_path / "cache" / f"{coarse['cache_key']}.npz") as c, \
            np.load(tmp_path / "cache" / f"{fine['cache_key']}.npz") as f:
        order = np.argsort(f["coord"])
        direct = np.mean(np.abs(np.log10(c["rho"]) - np.interp(c["coord"], f["coord"][order],
                                                                np.log10(f["rho"][order]))))
    assert coarse["L1_logrho"] == pytest.approx(direct, rel=1e-12)
    assert 0.0 < coarse["L1_logrho"] < 0.2
    assert "NOT an independent truth" in paths["markdown"].read_text()
