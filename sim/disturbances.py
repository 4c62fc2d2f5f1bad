"""Additive disturbances ``w_i(t)`` of eq. 1, acting on the plant only.

A disturbance is an acceleration (m/s^2) on an agent's velocity states, the model's
``disturbance_channels`` (world x, y and, where the vehicle has it, z; e.g. the quadcopter's
``(vx, vy, vz)``, the boat's ``(vx, vy)``). Each term is a pure
function of time; :class:`AgentDisturbance` sums the terms of one agent and maps them into the
state space, ``w(t)`` of shape (nx,).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from ltv_mpc.errors import bad_value
from ltv_mpc.models.base import FloatArray

#: Velocity state indices per model kind, in the order of an acceleration vector (x, y, z).


@dataclass(frozen=True, kw_only=True)
class Wind:
    """A constant acceleration on the velocity states over ``start <= t < stop``.

    Parameters
    ----------
    start, stop
        Window, in seconds.
    acceleration
        Acceleration vector (x, y, z), m/s^2.
    """

    start: float
    stop: float
    acceleration: tuple[float, float, float]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.start) and np.isfinite(self.stop) and self.stop > self.start):
            raise bad_value("wind.stop", self.stop, f"a finite time after start = {self.start}")
        if len(self.acceleration) != 3 or not np.all(np.isfinite(self.acceleration)):
            raise bad_value("wind.acceleration", self.acceleration, "3 finite numbers")

    def __call__(self, times: FloatArray) -> FloatArray:
        """Acceleration at ``times`` (shape (n,)), shape (n, 3)."""
        active = (times >= self.start - 1e-12) & (times < self.stop - 1e-12)
        return active[:, None] * np.asarray(self.acceleration, dtype=float)[None, :]


@dataclass(frozen=True, kw_only=True)
class Gust:
    """Seeded random gusts: a first-order (Ornstein-Uhlenbeck) acceleration over a window.

    The acceleration is a stationary Gauss-Markov process with standard deviation ``std`` per
    axis and correlation time ``tau``, sampled exactly on a grid of ``resolution`` seconds from
    ``seed`` and held between grid points; outside ``[start, stop)`` it is zero.

    Parameters
    ----------
    start, stop
        Window, in seconds.
    std
        Standard deviation per axis (x, y, z), m/s^2.
    tau
        Correlation time, in seconds.
    seed
        Seed of the random path.
    resolution
        Grid step of the sampled path, in seconds.
    """

    start: float
    stop: float
    std: tuple[float, float, float]
    tau: float = 1.0
    seed: int = 0
    resolution: float = 0.01
    _path: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.start) and np.isfinite(self.stop) and self.stop > self.start):
            raise bad_value("gust.stop", self.stop, f"a finite time after start = {self.start}")
        if len(self.std) != 3 or not all(np.isfinite(s) and s >= 0 for s in self.std):
            raise bad_value("gust.std", self.std, "3 non-negative numbers")
        for name in ("tau", "resolution"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise bad_value(f"gust.{name}", value, "a positive number")
        n = int(np.ceil((self.stop - self.start) / self.resolution)) + 1
        rng = np.random.default_rng(self.seed)
        a = np.exp(-self.resolution / self.tau)
        std = np.asarray(self.std, dtype=float)
        path = np.empty((n, 3))
        path[0] = std * rng.standard_normal(3)
        for k in range(1, n):
            path[k] = a * path[k - 1] + np.sqrt(1 - a * a) * std * rng.standard_normal(3)
        object.__setattr__(self, "_path", path)

    def __call__(self, times: FloatArray) -> FloatArray:
        """Acceleration at ``times`` (shape (n,)), shape (n, 3)."""
        active = (times >= self.start - 1e-12) & (times < self.stop - 1e-12)
        idx = np.clip(((times - self.start) / self.resolution + 1e-9).astype(int), 0,
                      len(self._path) - 1)
        return active[:, None] * self._path[idx]


Term = Wind | Gust


@dataclass(frozen=True)
class AgentDisturbance:
    """The disturbance of one agent: the sum of its terms, mapped into its state space.

    Parameters
    ----------
    channels
        State indices of the velocity the acceleration acts on, world x, y (and z), in that
        order: the model's ``disturbance_channels``.
    nx
        Number of states of the model.
    terms
        Winds and gusts acting on the agent.
    """

    channels: tuple[int, ...]
    nx: int
    terms: tuple[Term, ...] = ()

    def __call__(self, times: ArrayLike) -> FloatArray:
        """``w(t)`` at ``times`` (shape (n,)), shape (n, nx)."""
        t = np.atleast_1d(np.asarray(times, dtype=float))
        w = np.zeros((t.shape[0], self.nx))
        if not self.terms:
            return w
        acc = sum((term(t) for term in self.terms), start=np.zeros((t.shape[0], 3)))
        idx = self.channels
        w[:, list(idx)] = acc[:, : len(idx)]
        return w

    @property
    def active(self) -> bool:
        """Whether any term exists."""
        return bool(self.terms)


def wind_windows(terms: Sequence[Term]) -> list[tuple[float, float, FloatArray]]:
    """``(start, stop, acceleration)`` of the constant winds among ``terms`` (for plots)."""
    return [(w.start, w.stop, np.asarray(w.acceleration, dtype=float))
            for w in terms if isinstance(w, Wind)]
