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
    assert "| 0 / 1.2 / 5 (3) | 0 / 0.001 / 10 (3), 1 fallback step |" in z1000
    assert "| 0 / 0.5 / 5 (3) | 0 / 0.002 / 10 (3), 1 fallback step |" in near
