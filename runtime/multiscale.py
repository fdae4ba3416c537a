"""The multi-scale egocentric view: where the unsearched water is, at every distance.

The paper's windows see 13 x 13 cells around the boat; a boat whose window is searched water
has no input that points it anywhere. With ``ObsSpec.multiscale`` the observation goes on
with what a planner needs, all computed from the vehicle's own belief map, its pose and the
neighbours it hears:

* a pyramid of ``len(SIDES)`` levels; level ``s`` is a ``WINDOW x WINDOW`` grid of blocks of
  ``s x s`` cells centred on the vehicle's cell (block ``(i, j)`` covers the cells
  ``x + j s - s // 2 .. x + j s + s // 2``, the same for ``y`` and ``i``; rows north first), so
  the 3-cell level covers 27 x 27 cells, the 9-cell level 81 x 81 and the 27-cell level
  243 x 243: the whole of a 100 x 100 area from any cell of it. Three planes per level, each
  ``WINDOW**2`` long: the mean uncertainty ``eta`` of the block (cells outside the area count
  0: nothing to learn there), the share of the block that lies in the area, and
  ``1 - 0.5**n`` for the ``n`` *suspects* in the block (undeclared cells with ``T < 0``: a
  target more likely than not, worth another look);
* the ``NEIGHBOURS`` nearest other vehicles strictly within ``R_c`` (those a boat hears), as
  ``(dx / R_c, dy / R_c, 1)``, nearest first, zeros where there are fewer;
* the mission's progress ``k / k_max``.

Block sums come from integral images (one cumulative sum per map), so the cost is one pass
over each vehicle's map whatever the levels.
"""

from __future__ import annotations

import numpy as np

from runtime.belief import SensorModel

SIDES = (3, 9, 27)
"""Block side, in cells, of each pyramid level."""
WINDOW = 9
"""Blocks per side of each level (odd: the vehicle's block is the centre)."""
NEIGHBOURS = 4
"""Other vehicles listed by relative position."""
PLANES = 3
"""Planes per level: mean uncertainty, share inside the area, suspects."""
SIZE = len(SIDES) * PLANES * WINDOW**2 + 3 * NEIGHBOURS + 1
"""Length of the multi-scale part of the observation."""


def _integral(a: np.ndarray) -> np.ndarray:
    """(V, H + 1, W + 1) float64 integral images of (V, H, W) maps: [v, y, x] = sum of a[v, :y, :x]."""
    v, h, w = a.shape
    out = np.zeros((v, h + 1, w + 1), dtype=np.float64)
    np.cumsum(a, axis=1, dtype=np.float64, out=out[:, 1:, 1:])
    np.cumsum(out[:, 1:, 1:], axis=2, out=out[:, 1:, 1:])
    return out


def _box_sums(
    integral: np.ndarray, y0: np.ndarray, y1: np.ndarray, x0: np.ndarray, x1: np.ndarray
) -> np.ndarray:
    """(V, Ky, Kx) sums over the boxes [y0, y1) x [x0, x1) (already clipped to the map)."""
    v = np.arange(integral.shape[0])[:, None, None]
    ya, yb = y0[:, :, None], y1[:, :, None]
    xa, xb = x0[:, None, :], x1[:, None, :]
    return integral[v, yb, xb] - integral[v, ya, xb] - integral[v, yb, xa] + integral[v, ya, xa]


def pyramid(t: np.ndarray, pos: np.ndarray, sensor: SensorModel) -> np.ndarray:
    """(V, len(SIDES) * PLANES * WINDOW**2) float32: the pyramid of unpadded beliefs ``t``
    (V, H, W) around the cells ``pos`` (V, 2). ``sim_bridge.compiled.pyramid_compiled``
    computes the same values in the same order."""
    _, h, w = t.shape
    eta = _integral(np.exp(-sensor.beta_eta * np.abs(t)))
    suspect = _integral(((t < 0) & (t > -sensor.threshold)).astype(np.int32))
    k = np.arange(WINDOW) - WINDOW // 2
    parts = []
    for s in SIDES:
        x0 = pos[:, :1] + k[None] * s - s // 2
        y0 = pos[:, 1:] + k[None] * s - s // 2
        cx0, cx1 = np.clip(x0, 0, w), np.clip(x0 + s, 0, w)
        cy0, cy1 = np.clip(y0, 0, h), np.clip(y0 + s, 0, h)
        area = np.float64(s * s)
        inside = ((cy1 - cy0)[:, :, None] * (cx1 - cx0)[:, None, :]) / area
        n = np.rint(_box_sums(suspect, cy0, cy1, cx0, cx1))
        parts += [_box_sums(eta, cy0, cy1, cx0, cx1) / area, inside, 1.0 - 0.5**n]
    v = len(pos)
    return np.concatenate([p.reshape(v, -1) for p in parts], axis=1).astype(np.float32)


def neighbours(rel: np.ndarray, near: np.ndarray, r_c: float) -> np.ndarray:
    """(V, 3 * NEIGHBOURS) float32: the nearest ``near`` (V, K) offsets ``rel`` (V, K, 2), as
    ``(dx / r_c, dy / r_c, 1)``, nearest first (ties: lower index), zeros after the last."""
    v = near.shape[0]
    d2 = np.where(near, (rel.astype(np.float64) ** 2).sum(-1), np.inf)
    order = np.argsort(d2, axis=1, kind="stable")[:, :NEIGHBOURS]
    rows = np.arange(v)[:, None]
    ok = near[rows, order]
    feats = np.concatenate(
        [rel[rows, order].astype(np.float64) / r_c, np.ones((v, order.shape[1], 1))], axis=-1
    )
    out = np.zeros((v, NEIGHBOURS, 3), dtype=np.float32)
    out[:, : order.shape[1]] = np.where(ok[..., None], feats, 0.0)
    return out.reshape(v, -1)


def multiscale(
    t: np.ndarray | None,
    pos: np.ndarray,
    rel: np.ndarray,
    near: np.ndarray,
    progress: np.ndarray,
    r_c: float,
    sensor: SensorModel,
    levels: np.ndarray | None = None,
) -> np.ndarray:
    """(V, SIZE) float32: pyramid, neighbours and progress (the module's docstring); ``levels``:
    the pyramid already computed (by the simulator's compiled path; ``t`` is then not read),
    else ``t`` gives it."""
    prog = np.asarray(progress, dtype=np.float32).reshape(-1, 1)
    levels = pyramid(t, pos, sensor) if levels is None else levels
    return np.concatenate([levels, neighbours(rel, near, r_c), prog], axis=1)
