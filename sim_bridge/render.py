"""Map + trajectories pictures (paper Fig. 8) with matplotlib's Agg backend (no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from runtime.belief import SensorModel, declared, probability
from sim_bridge.batch import BatchCore


def figure(
    width: int,
    height: int,
    obstacles: np.ndarray,
    targets: np.ndarray,
    traj: np.ndarray,
    belief: np.ndarray | None,
    sensor: SensorModel,
    title: str,
    belief_label: str = "P(target), most certain vehicle",
) -> plt.Figure:
    """Tracks ``traj`` (T, N, 2) over the area, each vehicle its colour in the key, a circle at
    its start and a triangle at its end; with ``belief`` (M, H, W) log-odds maps, per cell the
    P(target) of the map most certain about it and the cells declared in any map. The key lists
    only what the picture shows (no obstacle entry where there is none)."""
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * height / width + 1.4), dpi=110)
    extent = (-0.5, width - 0.5, height - 0.5, -0.5)
    if belief is not None:
        best = np.take_along_axis(belief, np.abs(belief).argmax(0)[None], axis=0)[0]
        # light (clear) to dark red (target); a cell no map has looked at is grey, not a colour
        # that reads as a probability (or as sea)
        p = np.ma.masked_where((belief == 0).all(0), probability(best))
        cmap = plt.get_cmap("YlOrRd").with_extremes(bad="#c8c8c8")
        im = ax.imshow(p, cmap=cmap, vmin=0, vmax=1, origin="upper", extent=extent)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label=belief_label + " (grey: never looked at)")
        dy, dx = np.nonzero(declared(belief, sensor).any(0))
        if dx.size:
            ax.scatter(dx, dy, marker="s", s=40, facecolors="none", edgecolors="black", label="declared")
    oy, ox = np.nonzero(obstacles)
    if ox.size:
        ax.scatter(ox, oy, marker="s", s=12, c="tab:red", label="obstacle")
    ax.scatter(targets[:, 0], targets[:, 1], marker="x", s=50, c="black", label="target")
    colors = plt.cm.tab10(np.arange(traj.shape[1]) % 10)
    for i in range(traj.shape[1]):
        ax.plot(traj[:, i, 0], traj[:, i, 1], "-", lw=1.0, color=colors[i], label=f"usv-{i}")
        ax.plot(traj[0, i, 0], traj[0, i, 1], "o", ms=6, mfc="white", color=colors[i])
        ax.plot(traj[-1, i, 0], traj[-1, i, 1], "^", ms=8, color=colors[i])
    # one key entry each for the start and end markers, in grey: the colours are the vehicles'
    ax.plot([], [], "o", ms=6, mfc="white", color="grey", ls="none", label="start")
    ax.plot([], [], "^", ms=8, color="grey", ls="none", label="end")
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    ax.set_xlabel("x (east)")
    ax.set_ylabel("y (south)")
    ax.set_title(title)
    # below the map, where it covers no start, end or target
    ax.legend(
        loc="upper center",
        bbox_to_anchor=(0.5, -0.1),
        fontsize=7,
        framealpha=0.8,
        ncol=min(6, 3 + traj.shape[1]),
    )
    fig.tight_layout()
    return fig


def episode_figure(core: BatchCore, b: int = 0, title: str | None = None) -> plt.Figure:
    """Episode ``b`` of a batched core, with the vehicles' beliefs."""
    cfg, steps = core.cfg, int(core.steps[b])
    return figure(
        cfg.width,
        cfg.height,
        core.obst[b],
        core.targets[b],
        core.traj[b, : steps + 1],
        core.belief(b),
        cfg.sensor,
        title or f"{cfg.name}: step {steps}",
    )


def log_figure(log: dict) -> plt.Figure:
    """An episode log written by the Zenoh world: tracks, ground truth and the ground station's
    map (every vehicle's own scans pooled) where the log has it."""
    w, h = log["width"], log["height"]
    obst = np.zeros((h, w), dtype=bool)
    for y, x in log["obstacles"]:
        obst[y, x] = True
    o = log["outcome"]
    title = f"{o['scenario']} / {o['policy']} (swarm): {'found' if o['found'] else 'not found'} at step {o['steps']}"
    station = log.get("station_belief")
    belief = None if station is None else np.asarray(station, dtype=np.float32)[None]
    return figure(
        w,
        h,
        obst,
        np.array(log["targets"]).reshape(-1, 2),
        np.array(log["trajectories"]),
        belief,
        SensorModel(),
        title,
        belief_label="P(target), ground station (all scans)",
    )


def figure_to_rgb(fig: plt.Figure) -> np.ndarray:
    """(H, W, 3) uint8 pixels of a figure, which is then closed."""
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return rgb


def save(fig: plt.Figure, path: str | Path) -> Path:
    """Write ``fig`` as PNG to ``path`` (folders made as needed) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def risk_figure(curve: np.ndarray, max_false: float, max_missed: float, title: str) -> plt.Figure:
    """The completion test over one episode: ``curve`` (K, 2) the station map's P(a declared cell
    is empty) and P(an undeclared target remains) per step, on a log scale, with the budgets."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=110)
    k = np.arange(len(curve))
    floor = 1e-6
    ax.semilogy(k, np.maximum(curve[:, 1], floor), color="tab:red", label="P(an undeclared target remains)")
    ax.semilogy(k, np.maximum(curve[:, 0], floor), color="tab:blue", label="P(a declared cell is empty)")
    ax.axhline(max_missed, color="tab:red", ls=":", lw=1, label=f"budget {max_missed:g}")
    if max_false != max_missed:
        ax.axhline(max_false, color="tab:blue", ls=":", lw=1, label=f"budget {max_false:g}")
    ax.set_ylim(floor, 1.5)
    ax.set_xlabel("step")
    ax.set_ylabel("probability")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return fig
