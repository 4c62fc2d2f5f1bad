"""The in-process and on-disk caches of terminal ingredients."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from ltv_mpc.models import Boat
from terminal_sets import cache, compute, compute_terminal_ingredients

Q_B, R_B = np.diag([5.0, 5.0, 1, 1, 1, 1]), np.eye(3)


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path))
    cache.clear_memory()
    yield tmp_path / "terminal"
    cache.clear_memory()


def forbid_recomputation(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("alpha_bar was recomputed")
    monkeypatch.setattr(compute, "alpha_bar_bisection", fail)


def test_disk_round_trip_without_recomputation(fresh_cache, monkeypatch):
    first = compute_terminal_ingredients(Boat(), Q_B, R_B)
    files = list(fresh_cache.glob("*.json"))
    assert len(files) == 1
    data = json.loads(files[0].read_text())
    assert data["alpha_bar"] == first.alpha_bar
    cache.clear_memory()
    forbid_recomputation(monkeypatch)
    second = compute_terminal_ingredients(Boat(), Q_B, R_B)
    assert second.alpha_bar == first.alpha_bar
    assert second.binding_constraint == first.binding_constraint
    assert second.margins == first.margins
    np.testing.assert_array_equal(second.P, first.P)
    np.testing.assert_array_equal(second.K, first.K)
    assert compute_terminal_ingredients(Boat(), Q_B, R_B) is second  # memory hit


def test_cached_arrays_are_read_only(fresh_cache):
    ing = compute_terminal_ingredients(Boat(), Q_B, R_B)
    with pytest.raises(ValueError, match="read-only"):
        ing.P[0, 0] = 1.0


def test_corrupted_file_is_recomputed(fresh_cache, caplog):
    first = compute_terminal_ingredients(Boat(), Q_B, R_B)
    (path,) = fresh_cache.glob("*.json")
    path.write_text("{not json")
    cache.clear_memory()
    with caplog.at_level(logging.WARNING, logger="terminal_sets.cache"):
        again = compute_terminal_ingredients(Boat(), Q_B, R_B)
    assert again.alpha_bar == first.alpha_bar
    assert "unreadable" in caplog.text
    assert json.loads(path.read_text())["alpha_bar"] == first.alpha_bar  # rewritten


def test_unwritable_cache_does_not_fail(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv(cache.ENV_VAR, str(blocker))
    cache.clear_memory()
    ing = compute_terminal_ingredients(Boat(), Q_B, R_B)
    assert ing.alpha_bar > 0
    cache.clear_memory()


def test_use_cache_false_writes_nothing(fresh_cache):
    compute_terminal_ingredients(Boat(), Q_B, R_B, use_cache=False)
    assert not fresh_cache.exists() or not list(fresh_cache.glob("*.json"))


def test_key_depends_on_every_input():
    base = {"kappa": 0.5, "kappa_fraction": 0.9, "variant": "full", "seed": 0, "n_starts": 16}
    key = cache.cache_key(Boat(), Q_B, R_B, **base)
    assert key == cache.cache_key(Boat(), Q_B.copy(), R_B.copy(), **base)
    others = [
        cache.cache_key(Boat(d=0.2), Q_B, R_B, **base),
        cache.cache_key(Boat(), 2 * Q_B, R_B, **base),
        cache.cache_key(Boat(), Q_B, 2 * R_B, **base),
        cache.cache_key(Boat(), Q_B, R_B, **(base | {"kappa": 0.5 + 1e-12})),
        cache.cache_key(Boat(), Q_B, R_B, **(base | {"variant": "half"})),
        cache.cache_key(Boat(), Q_B, R_B, **(base | {"seed": 1})),
        cache.cache_key(Boat(), Q_B, R_B, **(base | {"n_starts": 8})),
        cache.cache_key(Boat(), Q_B, R_B, **(base | {"kappa": None})),
        cache.cache_key(Boat(), Q_B, R_B, **(base | {"kappa": None, "kappa_fraction": 0.8})),
    ]
    # a given kappa makes the fraction irrelevant
    assert key == cache.cache_key(Boat(), Q_B, R_B, **(base | {"kappa_fraction": 0.5}))
    assert len({key, *others}) == len(others) + 1


def test_a_cache_hit_computes_nothing(tmp_path):
    """A second process loads the ingredients without the LQR (nor python-control's import)."""
    import os
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from ltv_mpc.models import Boat\n"
            "from terminal_sets import compute_terminal_ingredients\n"
            "compute_terminal_ingredients(Boat(), np.diag([5., 5, 1, 1, 1, 1]), np.eye(3))\n"
            "print('control' in sys.modules)\n")
    env = {**os.environ, cache.ENV_VAR: str(tmp_path)}
    runs = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, check=True, timeout=300).stdout.split()[-1]
            for _ in range(2)]
    assert runs == ["True", "False"]
