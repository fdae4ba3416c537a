"""The policy's input (paper §4; docs/model.md, "Policy input"), shared by simulator, trainer and boat.

For vehicle ``i`` at ``(x_i, y_i)``, square windows centred on it, each side ``2R - 1``
(cells with ``|x - x_i| < R`` and ``|y - y_i| < R``), row-major with north up:

* w-map (``R_s``, 13 x 13): the belief scaled into [-1, 1] (``belief.scaled``); cells outside
  the area read +1 (nothing to find there);
* c-map (``R_c``, 17 x 17): a sum of Gaussians (``sigma_c`` cells) centred on the other
  vehicles strictly within ``R_c`` -- the vehicle itself is left out, it is always the centre;
* o-map (``R_o``, 5 x 5): 1 on obstacle cells and on cells outside the area;
* d-map (``R_d``, 9 x 9): 1 on the cells of other vehicles strictly within ``R_d``;
* the current heading, one-hot (8).

With ``multiscale`` on, the multi-scale
egocentric view of the whole map, the nearest neighbours' offsets and the mission's progress
``k / k_max`` come last (``runtime.multiscale``): the shipped network's input.

Maps are passed *padded* by ``pad`` cells on every side so that no window leaves the array;
``flat`` indices address the padded (Hp, Wp) plane.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from runtime.belief import SensorModel, scaled
from runtime.grid import M
from runtime.multiscale import SIZE as MULTISCALE_SIZE
from runtime.multiscale import multiscale

OBS_SPEC_VERSION = 1
LAYOUT_FIELDS = ("multiscale",)
"""The ObsSpec fields a model brings with it (``runtime.policies.onnx.model_layout``); the
others (radii, sigma) belong to the mission and must agree with the model."""


@dataclass(frozen=True)
class ObsSpec:
    """Window radii and options of the observation; its layout is part of the model contract."""

    r_s: int = 7
    """Sensing radius: w-map half-width + 1."""
    r_c: int = 9
    """Communication radius: c-map half-width + 1."""
    r_o: int = 3
    """Obstacle detection radius: o-map half-width + 1."""
    r_d: int = 5
    """Danger radius: d-map half-width + 1."""
    sigma_c: float = 2.0
    """Standard deviation, in cells, of each neighbour's Gaussian in the c-map."""
    multiscale: bool = False
    """Append the multi-scale egocentric view, the nearest neighbours' offsets and the
    mission's progress k / k_max (``runtime.multiscale``)."""

    def __post_init__(self) -> None:
        for name in ("r_s", "r_c", "r_o", "r_d"):
            if getattr(self, name) < 1:
                raise ValueError(f"ObsSpec.{name} must be >= 1, got {getattr(self, name)}")
        if self.sigma_c <= 0:
            raise ValueError(f"ObsSpec.sigma_c must be positive, got {self.sigma_c}")

    def side(self, r: int) -> int:
        return 2 * r - 1

    @property
    def parts(self) -> dict[str, int]:
        """Name -> length of each part of the flat observation, in order."""
        p = {
            "w": self.side(self.r_s) ** 2,
            "c": self.side(self.r_c) ** 2,
            "o": self.side(self.r_o) ** 2,
            "d": self.side(self.r_d) ** 2,
            "heading": M,
        }
        if self.multiscale:
            p["multiscale"] = MULTISCALE_SIZE
        return p

    @property
    def size(self) -> int:
        return sum(self.parts.values())

    @property
    def pad(self) -> int:
        """Padding a map needs so that every window and the sensing disc stay in the array."""
        return max(self.r_s, self.r_o, self.r_d)


def window_offsets(r: int, wp: int) -> np.ndarray:
    """Flat offsets (in a padded plane of width ``wp``) of a (2r-1)^2 window, row-major."""
    k = np.arange(-(r - 1), r)
    return (k[:, None] * wp + k[None, :]).ravel()


@functools.lru_cache(maxsize=64)
def _offsets(r: int, wp: int) -> np.ndarray:
    """``window_offsets``, computed once per (r, wp) and read-only: observe's hot path."""
    out = window_offsets(r, wp)
    out.flags.writeable = False
    return out


_HEADING_ONE_HOT = np.eye(M, dtype=np.float32)
_HEADING_ONE_HOT.flags.writeable = False


def disc_cells(r: float) -> tuple[np.ndarray, np.ndarray]:
    """(dy, dx) of the cells whose centres lie within Euclidean distance ``r``, row-major: the
    sensing disc, in the order scans carry their returns."""
    k = np.arange(-int(r), int(r) + 1)
    dy, dx = np.meshgrid(k, k, indexing="ij")
    keep = dx**2 + dy**2 <= r * r
    return dy[keep].astype(np.int64), dx[keep].astype(np.int64)


def disc_offsets(r: float, wp: int) -> np.ndarray:
    """Flat offsets of the sensing disc in a padded plane of width ``wp``."""
    dy, dx = disc_cells(r)
    return dy * wp + dx


def square_window(
    x: int, y: int, r: int, width: int, height: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells (ys, xs) of the (2r-1)^2 window around (x, y), row-major north first, and which of
    them lie inside a ``width x height`` area: the layout of a scan's obstacle bits."""
    k = np.arange(-(r - 1), r)
    ys, xs = np.meshgrid(y + k, x + k, indexing="ij")
    return ys, xs, (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)


def pad_map(a: np.ndarray, pad: int, value: float | bool) -> np.ndarray:
    """Pad the last two axes of ``a`` by ``pad`` cells of ``value``."""
    a = np.asarray(a)
    h, w = a.shape[-2:]
    # a filled array and one slice assignment: np.pad's result, at a fraction of its overhead
    out = np.full((*a.shape[:-2], h + 2 * pad, w + 2 * pad), value, dtype=a.dtype)
    out[..., pad : pad + h, pad : pad + w] = a
    return out


def centre_index(pos: np.ndarray, pad: int, wp: int) -> np.ndarray:
    """Flat padded index of the cells ``pos`` (..., 2)."""
    return (pos[..., 1] + pad) * wp + (pos[..., 0] + pad)


def _gauss_rows(grid: np.ndarray, centre: np.ndarray, sigma: float) -> np.ndarray:
    """(K, side) the 1-D Gaussians over ``grid`` centred on each of ``centre`` (K,)."""
    return np.exp(-((grid[None, :] - centre[:, None]) ** 2) / (2 * sigma**2))


@functools.lru_cache(maxsize=16)
def _gauss_patches(r: int, sigma: float) -> np.ndarray:
    """(side, side, side, side) float32: [dy + r - 1, dx + r - 1] is the c-map patch of a vehicle
    at whole-cell offset (dx, dy), computed as the general path computes it (same values)."""
    half = r - 1
    grid = np.arange(-half, r, dtype=np.float64)
    g = _gauss_rows(grid, grid, sigma)  # [offset, cell]
    out = (g[:, None, :, None] * g[None, :, None, :]).astype(np.float32)
    out.flags.writeable = False
    return out


def _sparse_patch(out: np.ndarray, rel: np.ndarray, valid: np.ndarray, r: int, fn: str, sigma: float) -> None:
    """Add, for every valid (vehicle, other) pair, a patch at the other's relative offset."""
    v, k = np.nonzero(valid)
    if v.size == 0:
        return
    half = r - 1
    if fn == "gauss":
        if np.issubdtype(rel.dtype, np.integer):  # whole cells: the patches are rows of a table
            patches = _gauss_patches(r, float(sigma))[rel[v, k, 1] + half, rel[v, k, 0] + half]
        else:
            grid = np.arange(-half, r, dtype=np.float64)
            gx = _gauss_rows(grid, rel[v, k, 0].astype(np.float64), sigma)
            gy = _gauss_rows(grid, rel[v, k, 1].astype(np.float64), sigma)
            patches = (gy[:, :, None] * gx[:, None, :]).astype(np.float32)
        np.add.at(out, v, patches)
    else:  # one cell at the other's position, if inside the window
        ix = rel[v, k, 0] + half
        iy = rel[v, k, 1] + half
        ok = (ix >= 0) & (ix <= 2 * half) & (iy >= 0) & (iy <= 2 * half)
        out[v[ok], iy[ok], ix[ok]] = 1.0


def observe(
    belief_p: np.ndarray,
    inside_p: np.ndarray,
    obstacle_p: np.ndarray,
    pos: np.ndarray,
    heading: np.ndarray,
    rel: np.ndarray,
    rel_valid: np.ndarray,
    spec: ObsSpec,
    sensor: SensorModel,
    shape: tuple[int, int] | None = None,
    progress: np.ndarray | None = None,
) -> np.ndarray:
    """Flat observations (V, spec.size) float32 of V vehicles.

    belief_p: (V, Hp, Wp) each vehicle's padded belief ``T``; inside_p: (Hp, Wp) bool, True on
    real cells; obstacle_p: (Hp, Wp), (V, Hp, Wp) or (E, Hp, Wp) bool, True on obstacles and
    outside cells ((E, Hp, Wp): each map shared by V / E consecutive vehicles, one episode's swarm);
    pos (V, 2), heading (V,); rel (V, K, 2) offsets of other vehicles from each vehicle and
    rel_valid (V, K) which of them exist. The shape (W, H) of the area and progress (V,)
    ``k / k_max`` are needed only with ``spec.multiscale``.
    """
    nv, _, wp = belief_p.shape
    pad = spec.pad
    centre = centre_index(pos, pad, wp)
    parts: list[np.ndarray] = []

    w_idx = centre[:, None] + _offsets(spec.r_s, wp)[None, :]
    rows = np.arange(nv)[:, None]
    w = scaled(belief_p.reshape(nv, -1)[rows, w_idx], sensor)
    w[~inside_p.ravel()[w_idx]] = 1.0
    parts.append(w)

    whole = np.issubdtype(rel.dtype, np.integer) and all(float(r).is_integer() for r in (spec.r_c, spec.r_d))
    if whole:  # whole cells and radii: d^2 < r^2 is exactly dist < r
        d2 = (rel * rel).sum(-1)
        near_c, near_d = d2 < spec.r_c**2, d2 < spec.r_d**2
    else:
        dist = np.sqrt((rel.astype(np.float64) ** 2).sum(-1))
        near_c, near_d = dist < spec.r_c, dist < spec.r_d
    sc = spec.side(spec.r_c)
    c = np.zeros((nv, sc, sc), dtype=np.float32)
    _sparse_patch(c, rel, rel_valid & near_c, spec.r_c, "gauss", spec.sigma_c)
    parts.append(c.reshape(nv, -1))

    o_idx = centre[:, None] + _offsets(spec.r_o, wp)[None, :]
    if obstacle_p.ndim == 2:
        o = obstacle_p.ravel()[o_idx]
    else:  # one map per vehicle, or per group of consecutive vehicles
        k = obstacle_p.shape[0]
        if nv % k:
            raise ValueError(f"{nv} vehicles cannot share {k} obstacle maps evenly")
        o = obstacle_p.reshape(k, -1)[rows // (nv // k), o_idx]
    parts.append(o.astype(np.float32))

    sd = spec.side(spec.r_d)
    d = np.zeros((nv, sd, sd), dtype=np.float32)
    _sparse_patch(d, rel, rel_valid & near_d, spec.r_d, "cell", 1.0)
    parts.append(d.reshape(nv, -1))

    parts.append(_HEADING_ONE_HOT[np.asarray(heading)])

    if spec.multiscale:
        if shape is None or progress is None:
            raise ValueError("multiscale needs shape and progress")
        t = belief_p[:, pad : pad + shape[1], pad : pad + shape[0]]
        parts.append(multiscale(t, pos, rel, rel_valid & near_c, progress, spec.r_c, sensor))
    return np.concatenate(parts, axis=1)
