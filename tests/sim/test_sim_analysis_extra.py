"""The notebook helpers added to sim.analysis."""

from types import SimpleNamespace

import numpy as np
import pytest

from sim.analysis import (
    FIGURES,
    PAPER_COLUMNS,
    alpha_vs_kappa,
    bench_rows,
    figure_png,
    format_table,
    paper_table,
    pivot,
    run_figures,
    sweep_grid,
    terminal_row,
)
from sim.scenario import builtin


def _summary(**extra):
    base = {"scenario": "s", "theta_initial": [-2 / 3, -1 / 3, 0.0],
            "theta_final": [-0.6666, -0.7333, 0.0], "theta_updates": 4, "messages_sent": 4,
            "messages_periodic": 60, "landing_offset_xy": 0.01, "landed": True}
    base.update(extra)
    return base


def test_paper_table_rounds_and_reads_V_o_at_t0():
    result = SimpleNamespace(summary=_summary(),
                             arrays={"agent0_V_o": np.array([0.02, 0.5, 0.1])})
    (row,) = paper_table([result])
    assert tuple(row) == PAPER_COLUMNS
    assert row["theta_t0"] == [-0.667, -0.333, 0.0]
    assert row["theta_final"] == [-0.667, -0.733, 0.0]
    assert row["V_o_t0"] == pytest.approx(0.02)
    assert row["theta_updates"] == 4 and row["messages_periodic"] == 60
    assert "| s |" in format_table([row])


def test_paper_table_without_V_o_gives_nan():
    (row,) = paper_table([SimpleNamespace(summary=_summary(), arrays={})])
    assert np.isnan(row["V_o_t0"])


def test_terminal_row_spectrum_and_volumes(quad_setup):
    model, _, _, ing = quad_setup
    P = ing["terminal_weight"]
    ti = SimpleNamespace(kind=model.kind, K=ing["terminal_gain"], P=P, kappa=0.9,
                         kappa_bound=1.0, r1=0.2, alpha_bar=0.19, binding_constraint="x")
    row = terminal_row(ti)
    eig = np.linalg.eigvalsh(P)
    assert row["P_eig_min"] == pytest.approx(eig[0])
    assert row["P_eig_max"] == pytest.approx(eig[-1])
    assert row["P_condition"] == pytest.approx(eig[-1] / eig[0])
    assert 0 < row["box_volume_ratio"] < row["polytope_volume_ratio"] < 1
    assert row["binding"] == "x" and row["alpha_bar"] == 0.19


def test_alpha_vs_kappa_calls_compute_per_fraction():
    calls = []

    def compute(model, Q, R, *, kappa_fraction):
        calls.append(kappa_fraction)
        return SimpleNamespace(kind="boat", kappa=2 * kappa_fraction, r1=1.0,
                               alpha_bar=kappa_fraction, binding_constraint="tau_y")

    rows = alpha_vs_kappa(None, None, None, [0.3, 0.9], compute=compute)
    assert calls == [0.3, 0.9]
    assert [r["kappa"] for r in rows] == [0.6, 1.8]
    assert [r["alpha_bar"] for r in rows] == [0.3, 0.9]


def test_sweep_grid_is_the_cartesian_product_and_pivots():
    seen = []

    def run(case):
        seen.append((case.epsilon, case.eta))
        return SimpleNamespace(summary={"messages_sent": int(100 * case.epsilon + case.eta)})

    rows = sweep_grid(builtin("nominal"), {"epsilon": [0.05, 0.1], "eta": [1, 2, 3]}, run=run)
    assert seen == [(e, h) for e in (0.05, 0.1) for h in (1, 2, 3)]
    assert all({"epsilon", "eta", "messages_sent"} <= set(r) for r in rows)
    ix, cx, table = pivot(rows[:-1], "epsilon", "eta", "messages_sent")
    assert ix == [0.05, 0.1] and cx == [1, 2, 3]
    assert table[0].tolist() == [6, 7, 8]
    assert table[1, :2].tolist() == [11, 12] and np.isnan(table[1, 2])


def test_figure_png_returns_png_bytes():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    data = figure_png(fig)
    assert data.startswith(b"\x89PNG")
    assert not plt.fignum_exists(fig.number)


def test_bench_rows_flattens_records_and_baselines():
    rec = {"loop": "scenario", "agent": "boat", "backend": "osqp", "first_step_ms": 50.0,
           "step_ms": {"median": 1.0, "p99": 2.0, "max": 3.0},
           "deadline_misses": {"period_100ms": 0, "budget_10ms": 1}, "landed": False}
    base = {**rec, "backend": None, "name": "ipopt"}
    del base["backend"]
    rows = bench_rows({"records": [rec], "baselines": [base]})
    assert rows[0]["median_ms"] == 1.0 and rows[0]["misses_budget_10ms"] == 1
    assert rows[1]["backend"] == "ipopt"
    assert bench_rows({}) == []


def test_run_figures_rejects_unknown_names(tmp_path):
    with pytest.raises(ValueError, match="names"):
        run_figures(SimpleNamespace(summary={}, arrays={}), tmp_path, ["nope"])


@pytest.mark.slow
def test_run_figures_draws_pngs_of_a_short_run(tmp_path):
    from sim.runner import run_scenario

    result = run_scenario(builtin("wind").replace(duration=0.6, name="short"))
    paths = run_figures(result, tmp_path / "figs", FIGURES)
    assert [p.name for p in paths] == [f"short-{n}.png" for n in FIGURES]
    assert all(p.read_bytes().startswith(b"\x89PNG") for p in paths)
    (row,) = paper_table([result])
    assert row["scenario"] == "short" and np.isfinite(row["V_o_t0"])
