"""The five PNGs of a run, drawn with matplotlib's Agg backend from a run directory.

``topview.png``
    Top view: actual paths and the t0 nominal predictions, theta(t0), theta_final, the
    platform at touchdown (the paper's Fig. 2).
``perspective.png``
    3D view with wind arrows along the quadcopter's path while the wind blows (Figs. 3-5).
``theta.png``
    theta(t) components as held by each agent (Fig. 6).
``alpha.png``
    alpha_i(t) with alpha_bar_i; the steps where the hard terminal constraint missed are marked.
``messages.png``
    Message timeline: one marker per message, per sender, against the periodic baseline.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sim.results import LoadedRun, load_run

COLOURS = {"quadcopter": "tab:blue", "boat": "tab:orange"}
FILES = ("topview.png", "perspective.png", "theta.png", "alpha.png", "messages.png")


def _agents(run: LoadedRun) -> list[tuple[int, str]]:
    return [(i, str(k)) for i, k in enumerate(run.arrays["kinds"])]


def _platform(ax: plt.Axes, centre: np.ndarray, heading: float, size: float) -> None:
    c, s = np.cos(heading), np.sin(heading)
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * size / 2
    rot = corners @ np.array([[c, s], [-s, c]])
    ax.plot(centre[0] + rot[:, 0], centre[1] + rot[:, 1], "k-", lw=1, label="platform")


def plot_topview(run: LoadedRun, path: Path) -> None:
    """Top view with actual and t0-predicted paths."""
    a = run.arrays
    fig, ax = plt.subplots(figsize=(6, 5))
    for i, kind in _agents(run):
        x = a[f"agent{i}_x"]
        col = COLOURS.get(kind, "k")
        ax.plot(x[:, 0], x[:, 1], "-", color=col, label=f"{kind} actual")
        pred = a[f"agent{i}_pred0_outputs"]
        ax.plot(pred[:, 0], pred[:, 1], "--", color=col, alpha=0.7,
                label=f"{kind} predicted at t0")
        ax.plot(x[0, 0], x[0, 1], "o", color=col)
    th0 = np.asarray(run.summary["theta_initial"])
    thf = np.asarray(run.summary["theta_final"])
    ax.plot(th0[0], th0[1], "kx", ms=9, label="theta(t0)")
    ax.plot(thf[0], thf[1], "k+", ms=11, label="theta final")
    boats = [i for i, k in _agents(run) if k == "boat"]
    if boats:
        b = a[f"agent{boats[0]}_x"][-1]
        _platform(ax, b[:2], float(b[2]), 1.0)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"{run.summary['scenario']}: top view")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_perspective(run: LoadedRun, path: Path) -> None:
    """3D paths with wind arrows where the wind acts."""
    a = run.arrays
    fig = plt.figure(figsize=(7, 5.5))
    ax = fig.add_subplot(projection="3d")
    t = a["t"]
    for i, kind in _agents(run):
        x = a[f"agent{i}_x"]
        y = x[:, :2]
        z = x[:, 2] if kind == "quadcopter" else np.zeros(len(x))
        ax.plot(y[:, 0], y[:, 1], z, color=COLOURS.get(kind, "k"), label=kind)
    for agent, start, stop, acc in zip(a["wind_agent"], a["wind_start"], a["wind_stop"],
                                       a["wind_acceleration"], strict=True):
        x = a[f"agent{int(agent)}_x"]
        kind = str(a["kinds"][int(agent)])
        idx = np.nonzero((t[:-1] >= start - 1e-9) & (t[:-1] < stop - 1e-9))[0][::2]
        if idx.size == 0:
            continue
        scale = 0.15
        z = x[idx, 2] if kind == "quadcopter" else np.zeros(idx.size)
        ax.quiver(x[idx, 0] - scale * acc[0], x[idx, 1] - scale * acc[1], z,
                  scale * acc[0], scale * acc[1], scale * acc[2], color="tab:red",
                  arrow_length_ratio=0.3, label="wind")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    ax.legend(unique.values(), unique.keys(), fontsize=8)
    ax.set_title(f"{run.summary['scenario']}: perspective")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_theta(run: LoadedRun, path: Path) -> None:
    """theta(t) per component, as held by each agent during the negotiation."""
    a = run.arrays
    t = a["t"][:-1]
    neg = a["negotiating"]
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(6, 5))
    for i, kind in _agents(run):
        th = np.where(neg[:, None], a[f"agent{i}_theta"], np.nan)
        for c, ax in enumerate(axes):
            ax.step(t, th[:, c], where="post", color=COLOURS.get(kind, "k"),
                    ls="-" if i == 0 else "--", label=f"held by {kind}")
    for c, ax in enumerate(axes):
        ax.set_ylabel(f"theta_{'xyz'[c]} [m]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(f"{run.summary['scenario']}: rendezvous point")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_alpha(run: LoadedRun, path: Path) -> None:
    """alpha_i(t) against alpha_bar_i; hard-terminal misses marked."""
    a = run.arrays
    t = a["t"][:-1]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i, kind in _agents(run):
        col = COLOURS.get(kind, "k")
        alpha = a[f"agent{i}_alpha"]
        ax.step(t, alpha, where="post", color=col, label=f"alpha {kind}")
        ax.axhline(float(a[f"agent{i}_alpha_bar"]), color=col, ls=":",
                   label=f"alpha_bar {kind}")
        miss = ~a[f"agent{i}_hard_satisfied"]
        if np.any(miss):
            ax.plot(t[miss], alpha[miss], "x", color=col, label=f"hard miss {kind}")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("alpha (P-norm)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"{run.summary['scenario']}: terminal radius")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_messages(run: LoadedRun, path: Path) -> None:
    """Message timeline per sender, with the counts of the periodic baseline."""
    a = run.arrays
    fig, ax = plt.subplots(figsize=(6, 2.8))
    kinds = _agents(run)
    for i, kind in kinds:
        mask = a["msg_sender"] == i
        ax.plot(a["msg_t"][mask], np.full(int(mask.sum()), i), "|", ms=14,
                color=COLOURS.get(kind, "k"), label=f"{kind}: {int(mask.sum())} sent")
    s = run.summary
    ax.set_yticks([i for i, _ in kinds], [k for _, k in kinds])
    ax.set_ylim(-0.7, len(kinds) - 0.3)
    ax.set_xlim(0, float(a["t"][-1]))
    ax.set_xlabel("t [s]")
    ax.set_title(f"{s['scenario']}: {s['messages_sent']} messages vs "
                 f"{s['messages_periodic']} periodic")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_run(run_dir: str | Path) -> list[Path]:
    """Write the five PNGs into ``run_dir``; returns their paths."""
    root = Path(run_dir)
    run = load_run(root)
    paths = [root / name for name in FILES]
    for fn, p in zip((plot_topview, plot_perspective, plot_theta, plot_alpha, plot_messages),
                     paths, strict=True):
        fn(run, p)
    return paths
