"""The five PNGs of a run, drawn with matplotlib's Agg backend from a run directory.

``topview.png``
    Top view: actual paths and the t0 nominal predictions, theta(t0), theta_final, the
    platform at touchdown (the paper's Fig. 2).
``perspective.png``
    3D view: the paths, the platform at touchdown, theta(t0), the theta updates and
    theta_final, and wind arrows along a path while the wind blows (Figs. 3-5).
``theta.png``
    theta(t) components as held by each agent (Fig. 6).
``alpha.png``
    alpha_i(t) with alpha_bar_i; the steps where the hard terminal constraint missed are
    marked, and so are rendezvous and touchdown, with a note on what alpha does there.
``messages.png``
    Message timeline: one marker per message, per sender, against the periodic baseline.

Each agent is drawn in its own colour (by index, from matplotlib's colour cycle) under the
label of its vehicle class; what an agent is (its role, output map, heading) comes from the
vehicle class of the kind recorded in the run (:func:`agent_styles`), never from comparing
the kind to a name. Each ``<name>_figure`` function returns the figure (for inspection);
``plot_<name>`` saves it.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from ltv_mpc.errors import LtvMpcError
from ltv_mpc.models.base import FloatArray
from ltv_mpc.models.registry import vehicle_class
from sim.results import LoadedRun, load_run
from sim.scenario import Scenario, load_scenario

logger = logging.getLogger(__name__)

FILES = ("topview.png", "perspective.png", "theta.png", "alpha.png", "messages.png")

#: ``Model.role`` of a vehicle that carries the landing platform.
PLATFORM_ROLE = "platform"


@dataclass(frozen=True, kw_only=True)
class AgentStyle:
    """How one agent of a run is drawn, from its index and its vehicle class.

    Attributes
    ----------
    index
        Agent index ``i`` in the run.
    kind
        Vehicle kind as recorded in the run.
    label
        The vehicle class's ``label``, followed by the index when several agents share it.
    role
        The vehicle class's ``role`` (``"lander"`` or ``"platform"``).
    colour
        Matplotlib colour, distinct for each agent (the colour cycle, by index).
    C
        Output matrix of the vehicle (default parameters), shape (3, nx): ``y = C x``.
    heading_index
        State index of the deck's heading (rad), ``None`` for vehicles without a deck.
    """

    index: int
    kind: str
    label: str
    role: str
    colour: str
    C: FloatArray
    heading_index: int | None

    def outputs(self, x: FloatArray) -> FloatArray:
        """Positions ``y = C x`` of states of shape (K, nx), shape (K, 3), metres."""
        return np.asarray(x, dtype=float) @ self.C.T


def agent_styles(kinds: Sequence[str]) -> list[AgentStyle]:
    """One :class:`AgentStyle` per recorded vehicle kind, in agent order.

    The class comes from :func:`ltv_mpc.models.registry.vehicle_class` (a registered name or
    ``"package.module:ClassName"``).

    Raises
    ------
    ConfigError
        If a kind names no vehicle class.
    """
    classes = [vehicle_class(str(kind), field=f"kinds[{i}]") for i, kind in enumerate(kinds)]
    shared = Counter(cls.label for cls in classes)
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return [AgentStyle(index=i, kind=str(kind), role=cls.role, colour=cycle[i % len(cycle)],
                       label=cls.label if shared[cls.label] == 1 else f"{cls.label} {i}",
                       C=np.asarray(cls().C, dtype=float), heading_index=cls.heading_index)
            for i, (kind, cls) in enumerate(zip(kinds, classes, strict=True))]


def _styles(run: LoadedRun) -> list[AgentStyle]:
    return agent_styles(list(run.log.kinds))


@dataclass(frozen=True)
class _Platform:
    size: float
    height: float


def _platform_geometry(scenario: Scenario | None) -> _Platform:
    if scenario is None:  # the dataclass defaults
        return _Platform(float(Scenario.platform_size), float(Scenario.platform_height))
    return _Platform(float(scenario.platform_size), float(scenario.platform_height))


def _last_finite(x: FloatArray) -> FloatArray:
    rows = np.nonzero(np.all(np.isfinite(x), axis=1))[0]
    return x[rows[-1]] if rows.size else x[-1]


def platform_pose(run: LoadedRun) -> tuple[FloatArray, float] | None:
    """``(centre_xy, heading)`` of the first platform vehicle at the run's last sample
    (touchdown, when the run ended there), or ``None`` without a platform vehicle."""
    for st in _styles(run):
        if st.role == PLATFORM_ROLE:
            x = _last_finite(np.asarray(run.log.agent(st.index).x, dtype=float))
            heading = 0.0 if st.heading_index is None else float(x[st.heading_index])
            return st.outputs(x[None, :])[0, :2], heading
    return None


def platform_corners(centre_xy: FloatArray, heading: float, size: float) -> FloatArray:
    """Corners of the square deck of side ``size`` (m) centred on ``centre_xy`` and turned
    by ``heading`` (rad), shape (4, 2), counter-clockwise."""
    c, s = np.cos(heading), np.sin(heading)
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * size / 2
    return np.asarray(centre_xy, dtype=float)[:2] + corners @ np.array([[c, s], [-s, c]])


def _theta_path(run: LoadedRun) -> FloatArray:
    th0 = np.asarray(run.summary["theta_initial"], dtype=float)
    msgs = np.asarray(run.log.messages.theta, dtype=float).reshape(-1, 3)
    return np.vstack([th0[None, :], msgs])


def _save(fig: Figure, path: Path, tight: bool = True) -> None:
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def topview_figure(run: LoadedRun, scenario: Scenario | None = None) -> Figure:
    """Top view with actual and t0-predicted paths, theta and the platform at touchdown."""
    log = run.log
    fig, ax = plt.subplots(figsize=(6, 5))
    for st in _styles(run):
        trace = log.agent(st.index)
        y = st.outputs(trace.x)
        ax.plot(y[:, 0], y[:, 1], "-", color=st.colour, label=f"{st.label} actual")
        pred = trace.pred0_outputs
        ax.plot(pred[:, 0], pred[:, 1], "--", color=st.colour, alpha=0.7,
                label=f"{st.label} predicted at t0")
        ax.plot(y[0, 0], y[0, 1], "o", color=st.colour)
    th0 = np.asarray(run.summary["theta_initial"])
    thf = np.asarray(run.summary["theta_final"])
    ax.plot(th0[0], th0[1], "kx", ms=9, label="theta(t0)")
    ax.plot(thf[0], thf[1], "k+", ms=11, label="theta final")
    pose = platform_pose(run)
    if pose is not None:
        sq = platform_corners(*pose, _platform_geometry(scenario).size)
        ax.fill(sq[:, 0], sq[:, 1], facecolor="0.8", edgecolor="k", lw=1,
                label="platform at touchdown")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"{run.summary['scenario']}: top view")
    return fig


def perspective_figure(run: LoadedRun, scenario: Scenario | None = None) -> Figure:
    """3D paths, the platform at touchdown, theta, and wind arrows where the wind acts."""
    log = run.log
    geometry = _platform_geometry(scenario)
    fig = plt.figure(figsize=(7, 5.5))
    ax: Any = fig.add_subplot(projection="3d")
    t = log.t
    styles = _styles(run)
    for st in styles:
        y = st.outputs(log.agent(st.index).x)
        ax.plot(y[:, 0], y[:, 1], y[:, 2], color=st.colour, label=st.label)
    pose = platform_pose(run)
    if pose is not None:
        sq = platform_corners(*pose, geometry.size)
        deck = np.column_stack([sq, np.full(4, geometry.height)])
        ax.add_collection3d(Poly3DCollection([deck], facecolor="0.6", alpha=0.4))
        rim = np.vstack([deck, deck[:1]])
        ax.plot(rim[:, 0], rim[:, 1], rim[:, 2], "k-", lw=1, label="platform at touchdown")
    path = _theta_path(run)
    if len(path) > 1:
        ax.plot(path[:, 0], path[:, 1], path[:, 2], "k:", lw=1, marker=".", ms=3,
                label=f"theta updates ({len(path) - 1})")
    th0 = np.asarray(run.summary["theta_initial"], dtype=float)
    thf = np.asarray(run.summary["theta_final"], dtype=float)
    ax.plot([th0[0]], [th0[1]], [th0[2]], "kx", ms=9, label="theta(t0)")
    ax.plot([thf[0]], [thf[1]], [thf[2]], "k+", ms=12, mew=2, label="theta final")
    winds = log.winds
    for agent, start, stop, acc in zip(winds.agent, winds.start, winds.stop,
                                       winds.acceleration, strict=True):
        y = styles[int(agent)].outputs(log.agent(int(agent)).x)
        idx = np.nonzero((t[:-1] >= start - 1e-9) & (t[:-1] < stop - 1e-9))[0][::2]
        if idx.size == 0:
            continue
        scale = 0.15
        ax.quiver(y[idx, 0] - scale * acc[0], y[idx, 1] - scale * acc[1], y[idx, 2],
                  scale * acc[0], scale * acc[1], scale * acc[2], color="tab:red",
                  arrow_length_ratio=0.3, label="wind")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    ax.legend(unique.values(), unique.keys(), fontsize=7)
    ax.set_title(f"{run.summary['scenario']}: perspective")
    return fig


def theta_figure(run: LoadedRun, scenario: Scenario | None = None) -> Figure:
    """theta(t) per component, as held by each agent during the negotiation."""
    log = run.log
    t = log.t[:-1]
    neg = log.negotiating
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(6, 5))
    for st in _styles(run):
        th = np.where(neg[:, None], log.agent(st.index).theta, np.nan)
        for c, ax in enumerate(axes):
            ax.step(t, th[:, c], where="post", color=st.colour,
                    ls="-" if st.index == 0 else "--", label=f"held by {st.label}")
    for c, ax in enumerate(axes):
        ax.set_ylabel(f"theta_{'xyz'[c]} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(f"{run.summary['scenario']}: rendezvous point")
    return fig


def alpha_note(run: LoadedRun) -> str:
    """What the alpha plot shows at rendezvous and touchdown, in words, from the run."""
    s = run.summary
    policy = s.get("alpha_policy", "lemma2")
    rule = {"lemma2": "grows by ||H_x dtheta||_P whenever theta moves (Lemma 2)",
            "capped": "grows by ||H_x dtheta||_P whenever theta moves, capped at alpha_bar",
            "fixed": "stays at alpha_bar"}.get(str(policy), f"follows the {policy} policy")
    parts = [f"alpha {rule}."]
    if s.get("rendezvous_time") is not None:
        parts.append(f"After rendezvous (t = {s['rendezvous_time']:.1f} s) a lander's theta "
                     "is the platform's measured position at every step, and each move of the "
                     "deck counts as a theta change.")
    if s.get("touchdown_time") is not None:
        parts.append(f"The run stops at touchdown (t = {s['touchdown_time']:.1f} s): "
                     "the curves end there.")
    else:
        parts.append("No touchdown: the curves end with the run.")
    return " ".join(parts)


def alpha_figure(run: LoadedRun, scenario: Scenario | None = None) -> Figure:
    """alpha_i(t) against alpha_bar_i; hard-terminal misses, rendezvous, touchdown marked."""
    log = run.log
    s = run.summary
    t = log.t
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for st in _styles(run):
        trace = log.agent(st.index)
        alpha = trace.alpha
        # held over the last period, up to the final sample (touchdown, when there was one)
        ax.stairs(alpha, t[: len(alpha) + 1], baseline=None, color=st.colour,
                  label=f"alpha {st.label}")
        ax.axhline(trace.alpha_bar, color=st.colour, ls=":",
                   label=f"alpha_bar {st.label}")
        miss = ~trace.hard_satisfied
        if np.any(miss):
            ax.plot(t[:-1][miss], alpha[miss], "x", color=st.colour,
                    label=f"hard miss {st.label}")
    if s.get("rendezvous_time") is not None:
        ax.axvline(float(s["rendezvous_time"]), color="0.4", ls="--", lw=0.8,
                   label="rendezvous")
    if s.get("touchdown_time") is not None:
        ax.axvline(float(s["touchdown_time"]), color="k", ls="-", lw=0.8,
                   label="touchdown (run ends)")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("alpha (P-norm)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"{s['scenario']}: terminal radius ({s.get('alpha_policy', 'lemma2')} policy)")
    fig.text(0.01, 0.01, alpha_note(run), fontsize=7, wrap=True, va="bottom")
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return fig


def messages_figure(run: LoadedRun, scenario: Scenario | None = None) -> Figure:
    """Message timeline per sender, with the counts of the periodic baseline."""
    log = run.log
    fig, ax = plt.subplots(figsize=(6, 2.8))
    styles = _styles(run)
    for st in styles:
        sent = log.messages.from_agent(st.index)
        ax.plot(sent.t, np.full(len(sent), st.index), "|", ms=14,
                color=st.colour, label=f"{st.label}: {len(sent)} sent")
    s = run.summary
    ax.set_yticks([st.index for st in styles], [st.label for st in styles])
    ax.set_ylim(-0.7, len(styles) - 0.3)
    ax.set_xlim(0, float(log.t[-1]))
    ax.set_xlabel("t [s]")
    ax.set_title(f"{s['scenario']}: {s['messages_sent']} messages vs "
                 f"{s['messages_periodic']} periodic")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(True, axis="x", alpha=0.3)
    return fig


def plot_topview(run: LoadedRun, path: Path, scenario: Scenario | None = None) -> None:
    """Save :func:`topview_figure` as a PNG at ``path``."""
    _save(topview_figure(run, scenario), path)


def plot_perspective(run: LoadedRun, path: Path, scenario: Scenario | None = None) -> None:
    """Save :func:`perspective_figure` as a PNG at ``path``."""
    _save(perspective_figure(run, scenario), path)


def plot_theta(run: LoadedRun, path: Path, scenario: Scenario | None = None) -> None:
    """Save :func:`theta_figure` as a PNG at ``path``."""
    _save(theta_figure(run, scenario), path)


def plot_alpha(run: LoadedRun, path: Path, scenario: Scenario | None = None) -> None:
    """Save :func:`alpha_figure` (laid out with room for its note) as a PNG at ``path``."""
    _save(alpha_figure(run, scenario), path, tight=False)


def plot_messages(run: LoadedRun, path: Path, scenario: Scenario | None = None) -> None:
    """Save :func:`messages_figure` as a PNG at ``path``."""
    _save(messages_figure(run, scenario), path)


def run_scenario_file(root: Path) -> Scenario | None:
    """The scenario of a run directory (``scenario.toml``), or ``None`` when it is missing or
    no longer loads (the plots then use the default platform geometry)."""
    path = root / "scenario.toml"
    if not path.is_file():
        return None
    try:
        return load_scenario(path)
    except (LtvMpcError, OSError) as exc:
        logger.warning("%s: %s; plotting with the default platform geometry", path, exc)
        return None


def plot_run(run_dir: str | Path) -> list[Path]:
    """Write the five PNGs into ``run_dir``; returns their paths."""
    root = Path(run_dir)
    run = load_run(root)
    scenario = run_scenario_file(root)
    paths = [root / name for name in FILES]
    for fn, p in zip((plot_topview, plot_perspective, plot_theta, plot_alpha, plot_messages),
                     paths, strict=True):
        fn(run, p, scenario)
    return paths
