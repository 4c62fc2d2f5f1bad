"""The descent guard of a lander, its go-around, and the classification of a touchdown.

``[landing] mode = "direct"`` is the paper's: after rendezvous the lander descends onto the
platform's measured position, and nothing keeps it up before. ``mode = "guarded"`` (default),
per lander (:class:`LanderGuard`):

- while its group negotiates (phase ``"hover"``) its MPC tracks the hover point, theta raised
  by ``safe_height`` (its trigger and stopping condition compare its output with that point),
  and its height is bounded below by ``deck + safe_height`` (a state bound of its MPC, the
  ``x_lower`` of :meth:`ltv_mpc.MPC.solve`) unless the horizontal distance to its pad, both as
  measured and as predicted at the end of the horizon, is within ``capture_radius``;
- after rendezvous (phase ``"descend"``) it descends onto the pad, tracking the platform's
  measured position; the same bound holds, so it comes below the safe height only once the
  pad is captured, and only over the pad;
- if the pad, once captured during the descent, leaves the capture radius, it goes around:
  back to ``"hover"`` (the bound brings it back to the safe height) and its group negotiates
  again;
- near the deck its sink rate is bounded (``vz >= -max(max_touchdown_speed / 2, h / 1 s)``,
  ``h`` the height above the deck) so that a touchdown under the model is a soft one.

Where a bound the plant cannot meet any more would be applied (the lander below the safe
height, or sinking too fast to stop above it even at full climb authority, or sinking faster
than the ramp), the bound handed to the MPC is relaxed to where it can stop with a fraction
:data:`CLIMB_MARGIN` of its climb authority, so the controller keeps a feasible problem. This
happens in a go-around (the lander was legitimately low over the pad) or after a disturbance;
the lowest height outside the capture radius is in the summary.

The states are found from the model, never from its kind: the height is the state that ``C``
maps to the output's third component, its rate the state the height's derivative depends on
(from the model's Jacobian at rest), and the climb authority the largest ``d(rate)/dt`` the
input bounds allow there.

A touchdown (:func:`classify_touchdown`) is ``off_platform`` when the lander is not over the
deck, ``hard_landing`` when its sink rate exceeds ``max_touchdown_speed``, else ``landed``; a
lander that never touches down is ``airborne``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ltv_mpc.errors import bad_value
from ltv_mpc.models.base import FloatArray, Model

LANDING_MODES = ("guarded", "direct")

#: Outcomes of a lander's run.
OUTCOMES = ("landed", "hard_landing", "off_platform", "airborne")

#: Rendezvous needs agreement: every member's theta within this distance of the others', m.
AGREEMENT_TOLERANCE = 1e-3

#: Time constant of the sink-rate ramp near the deck, s: ``|vz| <= h / SINK_TIME`` (at least
#: half the touchdown limit).
SINK_TIME = 1.0

#: Fraction of the climb authority assumed when relaxing a bound the lander already breaks
#: (small: the MPC's trust region on the inputs keeps it from using all of it at once).
CLIMB_MARGIN = 0.25

_MAX_HEIGHT = 1e3


@dataclass(frozen=True, kw_only=True)
class LandingConfig:
    """The ``[landing]`` table.

    Parameters
    ----------
    mode
        ``"guarded"`` (default) or ``"direct"`` (the paper's).
    safe_height
        Hover height above the deck while the group negotiates, m (> 0).
    capture_radius
        Horizontal distance to the pad within which the lander may go below the safe height,
        m (> 0).
    max_touchdown_speed
        Largest vertical speed of a touchdown that counts as landed, m/s (> 0).
    """

    mode: str = "guarded"
    safe_height: float = 1.0
    capture_radius: float = 0.3
    max_touchdown_speed: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in LANDING_MODES:
            raise bad_value("landing.mode", self.mode, f"one of {', '.join(LANDING_MODES)}")
        for name, high in (("safe_height", _MAX_HEIGHT), ("capture_radius", _MAX_HEIGHT),
                           ("max_touchdown_speed", 100.0)):
            value = getattr(self, name)
            if (isinstance(value, bool) or not isinstance(value, int | float)
                    or not math.isfinite(value) or not 0.0 < value <= high):
                raise bad_value(f"landing.{name}", value, f"a number in (0, {high:g}]")

    @property
    def guarded(self) -> bool:
        """Whether the guard is on."""
        return self.mode == "guarded"


def height_index(model: Model) -> int | None:
    """The state component that is the output's height (``C[2]`` a unit row), or ``None``."""
    row = np.asarray(model.C, dtype=float)[2]
    nz = np.flatnonzero(row)
    return int(nz[0]) if nz.size == 1 and row[nz[0]] == 1.0 else None


def climb_rate_index(model: Model) -> int | None:
    """The state the height's derivative depends on at rest (its vertical speed), or ``None``."""
    x_bar, u_bar = model.steady_state(np.zeros(3))
    A, _ = model.jacobians(x_bar, u_bar)
    row = np.asarray(model.C, dtype=float)[2] @ A
    nz = np.flatnonzero(np.abs(row) > 1e-12)
    return int(nz[0]) if nz.size == 1 else None


def climb_authority(model: Model, rate: int) -> float:
    """Largest upward ``d(x[rate])/dt`` the input bounds allow at rest, per unit of the rate."""
    x_bar, u_bar = model.steady_state(np.zeros(3))
    A, B = model.jacobians(x_bar, u_bar)
    gain = float((np.asarray(model.C, dtype=float)[2] @ A)[rate])
    b = B[rate] * math.copysign(1.0, gain)
    du = np.where(b > 0, model.u_upper - u_bar, model.u_lower - u_bar)
    return float(np.sum(np.where(np.isfinite(du), b * du, 0.0)))


def vertical_speed(model: Model, x: FloatArray, u: FloatArray) -> float:
    """``d y_z / dt`` at ``(x, u)``, m/s (negative when sinking)."""
    return float((np.asarray(model.C, dtype=float) @ model.f(x, u))[2])


class LanderGuard:
    """The descent guard of one lander (see the module docstring).

    Parameters
    ----------
    model
        The lander's model.
    config
        The ``[landing]`` table.
    deck
        Height of the deck plane, m.
    """

    def __init__(self, model: Model, config: LandingConfig, deck: float) -> None:
        self.model, self.config, self.deck = model, config, float(deck)
        self.z = height_index(model)
        self.rate = climb_rate_index(model)
        self.authority = (climb_authority(model, self.rate) if self.rate is not None
                          else 0.0)
        self.phase = "hover"
        self.go_arounds = 0
        self.captured = False
        self.was_captured = False  # captured at some step of the current descent

    @property
    def hover_offset(self) -> float:
        """How far above theta the lander aims now, m (``safe_height`` while hovering)."""
        return self.config.safe_height if self.phase == "hover" else 0.0

    def capture(self, lander_xy: FloatArray, predicted_xy: FloatArray, pad_xy: FloatArray,
                pad_predicted_xy: FloatArray) -> bool:
        """Whether the pad is within the capture radius, as measured and as predicted."""
        r = self.config.capture_radius
        self.captured = bool(np.linalg.norm(lander_xy - pad_xy) <= r
                             and np.linalg.norm(predicted_xy - pad_predicted_xy) <= r)
        if self.phase == "descend" and self.captured:
            self.was_captured = True
        return self.captured

    def start_descent(self) -> None:
        """Rendezvous: descend onto the pad (below the safe height once it is captured)."""
        self.phase = "descend"
        self.was_captured = False

    def go_around(self) -> None:
        """Back to the hover point (its group negotiates again)."""
        self.phase = "hover"
        self.was_captured = False
        self.go_arounds += 1

    def check_go_around(self) -> bool:
        """Whether the pad, captured during this descent, has left the capture radius."""
        return self.phase == "descend" and self.was_captured and not self.captured

    def bounds(self, x: FloatArray) -> FloatArray:
        """This step's lower state bounds for the MPC, shape (nx,), NaN = the model's."""
        lo = np.full(self.model.nx, np.nan)
        if self.z is None:
            return lo
        h_rate = float(x[self.rate]) if self.rate is not None else 0.0
        sinking = max(-h_rate, 0.0)
        if not self.captured:
            floor = self.deck + self.config.safe_height
            z = float(x[self.z])
            if self.authority <= 0.0:
                floor = min(floor, z)
            elif z - sinking ** 2 / (2.0 * self.authority) < floor:
                # it cannot stop above the safe height any more: stop where it gently can
                floor = min(floor, z - sinking ** 2 / (2.0 * CLIMB_MARGIN * self.authority))
            lo[self.z] = floor
        if self.rate is not None:
            h = max(float(x[self.z]) - self.deck, 0.0)
            limit = max(0.5 * self.config.max_touchdown_speed, h / SINK_TIME)
            model_lo = float(self.model.x_lower[self.rate])
            v_floor = max(-limit, model_lo)
            lo[self.rate] = min(v_floor, h_rate) if h_rate < v_floor else v_floor
        return lo


def classify_touchdown(*, on_deck: bool, speed: float, config: LandingConfig) -> str:
    """``off_platform``, ``hard_landing`` (sink rate above the limit) or ``landed``."""
    if not on_deck:
        return "off_platform"
    return "hard_landing" if speed > config.max_touchdown_speed else "landed"
