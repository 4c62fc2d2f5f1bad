"""Shared fixtures: a private cache directory and the paper's ingredients, computed once."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from ltv_mpc.models import Model
from terminal_sets import TerminalIngredients, compute_terminal_ingredients
from terminal_sets.cache import ENV_VAR
from terminal_sets.report import paper_model, paper_weights


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Point the on-disk cache at a temporary directory for the whole session."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(ENV_VAR, str(tmp_path_factory.mktemp("ltv-mpc-cache")))
        yield


@dataclass(frozen=True, kw_only=True)
class Agent:
    model: Model
    Q: np.ndarray
    R: np.ndarray
    ingredients: TerminalIngredients


def make_agent(kind: str, **options: object) -> Agent:
    model = paper_model(kind)
    Q, R = paper_weights(kind)
    ing = compute_terminal_ingredients(model, Q, R, **options)  # type: ignore[arg-type]
    return Agent(model=model, Q=Q, R=R, ingredients=ing)


@pytest.fixture(scope="session", params=["quadcopter", "boat"])
def agent(request: pytest.FixtureRequest, private_cache: None) -> Agent:
    """Paper weights, kappa = 0.9 of its bound, variant "full"."""
    return make_agent(request.param)


@pytest.fixture(scope="session")
def decrease_bound_agent(private_cache: None) -> Agent:
    """Quadcopter with kappa = 0.3 of its bound: there the decrease condition binds."""
    return make_agent("quadcopter", kappa_fraction=0.3)
