"""Map + trajectories pictures (paper Fig. 8) with matplotlib's Agg backend (no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from runtime.belief import declared, probability
from sim_bridge.batch import BatchCore


def episode_figure(core: BatchCore, b: int = 0, title: str | None = None) -> plt.Figure:
    """Episode ``b`` of ``core``: per cell the P(target) of the vehicle most certain about it,
    obstacles, true targets, cells declared in any map and every vehicle's track."""
    cfg = core.cfg
    belief = core.belief(b)
    # per cell, the belief of the vehicle most certain about it (largest |T|)
    best = np.take_along_axis(belief, np.abs(belief).argmax(0)[None], axis=0)[0]
    p_best = probability(best)
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * cfg.height / cfg.width + 0.4), dpi=110)
    im = ax.imshow(
        p_best,
        cmap="Blues",
        vmin=0,
        vmax=1,
        origin="upper",
        extent=(-0.5, cfg.width - 0.5, cfg.height - 0.5, -0.5),
    )
    oy, ox = np.nonzero(core.obst[b])
    ax.scatter(ox, oy, marker="s", s=12, c="tab:red", label="obstacle")
    dy, dx = np.nonzero(declared(belief, cfg.sensor).any(0))
    ax.scatter(dx, dy, marker="s", s=40, facecolors="none", edgecolors="black", label="declared")
    tx, ty = core.targets[b].T
    ax.scatter(tx, ty, marker="x", s=50, c="black", label="target")
    steps = int(core.t[b])
    colors = plt.cm.tab10(np.arange(core.N) % 10)
    for i in range(core.N):
        tr = core.traj[b, : steps + 1, i]
        ax.plot(tr[:, 0], tr[:, 1], "-", lw=1.0, color=colors[i])
        ax.plot(tr[-1, 0], tr[-1, 1], "^", ms=8, color=colors[i])
    ax.set_xlim(-0.5, cfg.width - 0.5)
    ax.set_ylim(cfg.height - 0.5, -0.5)
    ax.set_xlabel("x (east)")
    ax.set_ylabel("y (south)")
    ax.set_title(title or f"{cfg.name}: step {steps}")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="P(target), most certain vehicle")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    return fig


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
