"""``opvc sweep``: rows, files, offline cases, the Dask backend and bad input.

One turn of the paper's cylinder (T ≈ 2.2 s, K = 200 TOPP intervals, 401 IK nodes) keeps every run
well under a second. The velocity noise is small enough that every run finishes, large enough that
seed 0 and seed 1 differ.
"""

from __future__ import annotations

import csv
import json

import pytest

from opvc_codegen.scenario import apply_overrides, load_scenario
from opvc_runtime.app.cli import main
from opvc_runtime.app.sweep import offline_key, split_values, sweep
import contract

# one worker: the `local` sweep starts the fork server the other sweeps here reuse
pytestmark = [pytest.mark.dart, pytest.mark.slow, pytest.mark.xdist_group("sweep")]

ONE_TURN = ('[scenario]\nname = "one_turn"\n[path]\nx = "0.484 + 0.2*cos(2*pi*s)"\n'
            'y = "0.2*sin(2*pi*s)"\nz = "0.25*s/3"\n[grid]\ntopp_intervals = 200\nik_points = 401\n')
NOISE = "sensors.dq_noise_std"
VARY = [("grid.topp_intervals", [200, 240]), (NOISE, [0.0, 2e-5])]


def _numbers(row):
    """A row without its wall time (the only part that may differ run to run)."""
    return {k: v for k, v in row.items() if k != "wall_time_s"}


@pytest.fixture(scope="module")
def scen(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep") / "one_turn.toml"
    path.write_text(ONE_TURN)
    return path


@pytest.fixture(scope="module")
def local(scen, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep_local")
    return sweep(str(scen), VARY, 2, ["opvc"], out, workers=2, progress=False), out


def test_local_pool_writes_rows_csv_and_figures(local):
    res, out = local
    runs = json.loads((out / "sweep.json").read_text())["runs"]
    assert len(runs) == 2 * 2 * 2
    # fixed order: cell (topp_intervals, noise), then label, then seed
    assert [(r["grid.topp_intervals"], r[NOISE], r["label"], r["seed"]) for r in runs] == [
        (k, n, "opvc", s) for k in (200, 240) for n in (0.0, 2e-5) for s in (0, 1)]
    for r in runs:
        assert r["status"] != "error", r["message"]
        assert r["T"] is not None and r["emax_mm"] > 0
    for i in (0, 4):  # without noise the seed changes nothing, with noise it does
        assert _numbers(runs[i]) | {"seed": 1} == _numbers(runs[i + 1])
        assert runs[i + 2]["emax_mm"] != runs[i + 3]["emax_mm"]
        assert runs[i + 2]["T"] != runs[i]["T"]
    with open(out / "sweep.csv") as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(runs)
    assert set(table[0]) == set(runs[0])
    assert float(table[3]["T"]) == pytest.approx(runs[3]["T"], rel=contract.FORMULA_TOL)
    for key, _ in VARY:
        fig = out / f"sweep_{key}.png"
        assert fig.stat().st_size > 10_000
    assert len((out / "summary.txt").read_text().splitlines()) == 2 + 4  # header, rule, 4 cells
    md = (out / "summary.md").read_text().splitlines()
    assert md[0].startswith("_Produced by `") and len(md) == 2 + 2 + 4  # provenance, blank, header, rule
    assert [e["label"] for e in res["summary"]] == ["opvc"] * 4


def test_offline_pipeline_once_per_offline_case(local, scen):
    res, _ = local
    cases = res["offline_cases"]
    # topp_intervals changes the offline result, sensor noise does not: 2 cases for 4 cells
    assert len(cases) == 2
    assert [c["cell"]["grid.topp_intervals"] for c in cases] == [200, 240]
    assert cases[0]["T_nominal"] != cases[1]["T_nominal"]
    for r in res["runs"]:
        case = cases[0] if r["grid.topp_intervals"] == 200 else cases[1]
        assert r["T_nominal"] == case["T_nominal"]
    sc = load_scenario(str(scen))
    for online in ({"opvc.w_high": 9.0}, {"controller.law": "experiment"}, {"sensors.seed": 3},
                   {"true_model.viscous_friction": [0.1] * 7}, {"critical.criterion": "points"}):
        assert offline_key(apply_overrides(sc, online)) == offline_key(sc)
    assert offline_key(apply_overrides(sc, {"grid.ik_points": 601})) != offline_key(sc)


def test_row_equals_a_direct_run(local, scen):
    """A sweep row is the run `opvc reproduce` would make with sensors.seed = the row's seed
    (the offline result shipped by pickle, bit for bit)."""
    from opvc_runtime.app.commands import row_method
    from opvc_runtime.simulation.simulate import build_offline, simulate

    res, _ = local
    assert res["seed_key"] == "sensors.seed"  # the [sensors] section exists: --seeds set it
    sc = apply_overrides(load_scenario(str(scen)),
                         {"grid.topp_intervals": 240, NOISE: 2e-5, "sensors.seed": 1})
    method, params = row_method(sc, "opvc")
    direct = simulate(build_offline(sc), method, params, label="opvc").metrics()
    row = res["runs"][7]
    assert (row["grid.topp_intervals"], row[NOISE], row["seed"]) == (240, 2e-5, 1)
    assert {k: row[k] for k in direct if k != "wall_time_s"} == _numbers(direct)


def test_dask_cluster_gives_the_local_pool_numbers(local, scen, tmp_path):
    """Same numbers on a Dask cluster; the k_γ search held fixed; a failing cell is rows, not a crash."""
    distributed = pytest.importorskip("distributed")
    res, _ = local
    # masses x30: the robot cannot hold itself, the offline pipeline of that cell fails
    vary = [("true_model.mass_scale", [1.1, 30.0])]
    with distributed.LocalCluster(n_workers=1, processes=False, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        dres = sweep(str(scen), vary, 2, ["opvc", "adaptive_min_k_gamma"], tmp_path,
                     scheduler=cluster.scheduler_address, progress=False, figures=False)
    assert dres["backend"].startswith("dask")
    assert len(dres["runs"]) == 2 * 2 * 2
    good = [r for r in dres["runs"] if r["true_model.mass_scale"] == 1.1]
    bad = [r for r in dres["runs"] if r["true_model.mass_scale"] == 30.0]
    # mass_scale = 1.1 is the scenario's default: the local pool's (200, no noise) rows
    opvc = [r for r in good if r["label"] == "opvc"]
    local_opvc = res["runs"][:2]
    keys = [k for k in _numbers(local_opvc[0]) if k not in ("grid.topp_intervals", NOISE)]
    assert [{k: r[k] for k in keys} for r in opvc] == [{k: r[k] for k in keys} for r in local_opvc]
    # adaptive_min_k_gamma: k_γ searched on seed 0 of the cell, then held fixed for seed 1
    seed0, seed1 = [r for r in good if r["label"] == "adaptive_min_k_gamma"]
    assert (seed0["seed"], seed1["seed"]) == (0, 1)
    k = seed0["params"]["k_gamma"]
    assert seed0["k_gamma_tried"][-1][0] == k and len(seed0["k_gamma_tried"]) >= 2
    assert seed1["params"]["k_gamma"] == k and seed1["k_gamma_tried"] is None
    assert seed1["k_gamma_search"] == "held fixed from seed 0"
    assert len(bad) == 4
    for r in bad:
        assert r["status"] == "error" and "ToppInfeasibleError" in r["message"] and r["T"] is None
    assert [c.get("error") is None for c in dres["offline_cases"]] == [True, False]
    assert [e["errors"] for e in dres["summary"]] == [0, 0, 2, 2]


def test_pool_workers_fork_from_the_server_with_the_parents_environment(local, monkeypatch, tmp_path):
    """Local-pool workers come from the fork server (started by the `local` sweep in this
    process, before this test changed anything), not from this process, which holds CasADi and
    IPOPT state; they still run with this process's environment and working directory as the
    pool starts, as spawned workers would."""
    import os

    from opvc_runtime.app import sweep as sw

    assert sw.pool_context().get_start_method() == "forkserver"
    monkeypatch.setenv("OPVC_SWEEP_PROBE", "42")
    monkeypatch.chdir(tmp_path)
    pool = sw.LocalPool(1, {})
    try:
        ppid = pool.ex.submit(os.getppid).result()
        assert ppid != os.getpid()
        assert pool.ex.submit(os.getenv, "OPVC_SWEEP_PROBE").result() == "42"
        assert pool.ex.submit(os.getcwd).result() == str(tmp_path)
    finally:
        pool.close()


def test_split_values_keeps_lists_and_strings():
    assert split_values('0, 1e-3,[1, 2, 3],"a,b"') == ["0", "1e-3", "[1, 2, 3]", '"a,b"']


@pytest.mark.parametrize("args, words", [
    (["--vary", "opvc.nonsense=1,2", "--seeds", "2"], ["opvc.nonsense", "unknown key 'nonsense'"]),
    (["--vary", "opvc.w_high=1000,lots", "--seeds", "2"], ["opvc.w_high=lots", "must be int/float"]),
    (["--vary", "opvc.w_high=1000", "--seeds", "0"], ["--seeds", ">= 1"]),
    (["--vary", "opvc.w_high=1000", "--seeds", "1", "--scheduler", "tcp://127.0.0.1:1"],
     ["--scheduler", "tcp://127.0.0.1:1", "no Dask scheduler"]),
    (["--vary", "opvc.w_high=1000", "--seeds", "1", "--methods", "opvc,fastest"], ["--methods", "fastest"]),
])
def test_bad_input_is_one_line_and_exit_2(scen, tmp_path, capsys, args, words):
    argv = ["sweep", str(scen), "--methods", "opvc", "--out", str(tmp_path / "o"), "--quiet", *args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    for w in words:
        assert w in err
    assert not (tmp_path / "o" / "sweep.json").exists()


def test_unwritable_out_is_one_line_and_exit_2(scen, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    argv = ["sweep", str(scen), "--vary", "opvc.w_high=1000", "--seeds", "1", "--methods", "opvc",
            "--out", str(blocker / "out"), "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--out" in err and "writable" in err


def test_counts_split_by_status_and_inversions_apart(scen, tmp_path):
    """finished / overran_end / failed (did_not_finish, diverged, error) are separate counts in
    the summary, its table and the figure, and runs with inversions are counted apart: on one
    turn under the paper's law (13) (``terminal_stop = false``) PVC finishes with inversions, the
    paper's adaptive k_γ reaches s = 1 still moving without any, and masses ×1.3 make the offline
    pipeline fail (error rows)."""
    from opvc_runtime.app.sweep_report import STATUS_GROUPS

    literal = tmp_path / "one_turn_literal.toml"
    literal.write_text(scen.read_text() + "[pvc]\nterminal_stop = false\n")
    res = sweep(str(literal), [("true_model.mass_scale", [1.1, 1.3])], 1,
                ["pvc", "adaptive_paper_k_gamma"], tmp_path, workers=1, progress=False)  # (2: `local`)
    by = {(e["cell"]["true_model.mass_scale"], e["label"]): e for e in res["summary"]}
    for e in res["summary"]:
        rs = [r for r in res["runs"] if r["label"] == e["label"]
              and r["true_model.mass_scale"] == e["cell"]["true_model.mass_scale"]]
        for group, members in STATUS_GROUPS.items():
            assert e[group] == sum(r["status"] in members for r in rs)
        assert e["finished"] + e["overran_end"] + e["failed"] == e["runs"] == 1
        assert e["inverted"] == sum(bool(r["bound_inversions"]) for r in rs)
    assert (by[1.1, "pvc"]["finished"], by[1.1, "pvc"]["inverted"]) == (1, 1)
    ada = by[1.1, "adaptive_paper_k_gamma"]
    assert (ada["overran_end"], ada["inverted"], ada["not_finished"]) == (1, 0, 1)
    assert all(by[1.3, m]["failed"] == 1 and by[1.3, m]["errors"] == 1
               for m in ("pvc", "adaptive_paper_k_gamma"))
    text = (tmp_path / "summary.txt").read_text().splitlines()
    assert text[0].split()[-5:] == ["finished", "overran_end", "failed", "inverted", "statuses"]
    row = next(line for line in text if "1.1" in line and "adaptive_paper" in line).split()
    assert row[-6:-2] == ["0/1", "1/1", "0/1", "0/1"]  # finished, overran_end, failed, inverted
    assert (tmp_path / "sweep_true_model.mass_scale.png").stat().st_size > 10_000


def test_cases_sharing_a_nominal_model_solve_its_topp_once(tmp_path, monkeypatch):
    """The sweep's offline cases go through pipeline.cached_offline: two payloads on one nominal
    model are two offline cases but three TOPP solves (one nominal, two true), and the case that
    reuses the nominal solve has the numbers of an uncached run_offline."""
    from opvc_codegen import topp
    from opvc_codegen.pipeline import run_offline

    f = tmp_path / "memo_sweep.toml"
    # (z = 0.36: a nominal TOPP problem no other test poses, so none is remembered yet)
    f.write_text('[scenario]\nname = "sweep memo arc"\n[path]\nx = "0.5 + 0.05*cos(pi*s)"\n'
                 'y = "0.05*sin(pi*s)"\nz = "0.36"\n[grid]\ntopp_intervals = 40\nik_points = 81\n')
    calls = []
    solve = topp.solve_topp
    monkeypatch.setattr(topp, "solve_topp", lambda *a, **k: calls.append(a[0]) or solve(*a, **k))
    res = sweep(str(f), [("true_model.payload_kg", [0.2, 0.4])], 1, ["pvc"], tmp_path / "out",
                workers=1, progress=False, figures=False)  # (figures: the two tests above)
    cases = res["offline_cases"]
    assert len(cases) == 2 and len(calls) == 3
    direct = run_offline(apply_overrides(load_scenario(str(f)), cases[1]["cell"]))  # the reused one
    assert (cases[1]["T_nominal"], cases[1]["T_true"]) == (direct.T_nominal, direct.T_true)
    assert cases[0]["T_nominal"] == cases[1]["T_nominal"] and cases[0]["T_true"] != cases[1]["T_true"]
