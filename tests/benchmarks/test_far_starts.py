"""The far-start table pairs each case's absolute and deviation runs, in the case order."""

from __future__ import annotations

from benchmarks.far_starts import CASES, render


def _row(case, deviations, plan):
    return {"case": case, "backend": "osqp", "deviations": deviations, "steps": 40,
            "plant_excess": 0.0, "plan_excess": plan, "iterations_sum": 10 if deviations else 5,
            "iterations_max": 3, "fallback_steps": 1 if deviations else 0}


def test_each_row_holds_the_absolute_run_then_the_deviations_run():
    rows = [_row("near", True, 0.002), _row("z1000", False, 1.2), _row("near", False, 0.5),
            _row("z1000", True, 0.001)]
    lines = [ln for ln in render(rows).splitlines() if ln.startswith("| ") and "osqp" in ln]
    assert [ln.split(" ")[1] for ln in lines] == [c for c in CASES if c in ("z1000", "near")]
    z1000, near = lines
    assert "| 0 / 1.2 / 5 (3) | 0 / 0.001 / 10 (3); fallbacks: 1 |" in z1000
    assert "| 0 / 0.5 / 5 (3) | 0 / 0.002 / 10 (3); fallbacks: 1 |" in near


def test_a_cell_names_the_bounds_the_plans_exceed_most_and_the_unsolved_steps():
    row = {**_row("x1000", False, 2.2), "not_solved_steps": 7,
           "plan_excess_by_bound": {"vz": 0.49, "phi": 1.25, "speed": 2.2}}
    other = _row("x1000", True, 0.03)
    line = next(ln for ln in render([row, other]).splitlines() if ln.startswith("| x1000"))
    assert "| 0 / 2.2 (speed 2.2, phi 1.2) / 5 (3); not solved: 7 |" in line


def test_a_run_reports_the_plant_and_plan_excess_of_its_steps():
    """Three steps of the boat on |omega| <= 0.5: the plant keeps the bound; the record names
    the case, counts every step's iterations and no fallback."""
    from benchmarks.far_starts import run_case

    row = run_case("omega", "osqp", False, 3)
    assert row["case"] == "omega" and row["steps"] == 3
    assert row["plant_excess"] <= 1e-5 and row["fallback_steps"] == 0
    assert row["iterations_sum"] >= row["iterations_max"] >= 1
