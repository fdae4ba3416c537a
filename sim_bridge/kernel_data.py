"""The named structures the compiled kernels (``sim_bridge.kernel``, ``sim_bridge.compiled``) take.

numba passes a NamedTuple to compiled code as a tuple whose fields keep their names and types,
so the kernels read every field by name (``geo.r_d2``, ``st.logodds``): a field cannot be taken
for its neighbour, as it could when the kernels unpacked plain tuples by position.
``sim_bridge.compiled.CompiledCore`` builds them, by keyword, from one core's arrays (which the
core updates in place and never rebinds).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Geometry(NamedTuple):
    """What ``step`` needs of the area and the sensor (constants of one core)."""

    pad: int
    wp: int  # padded width
    width: int
    height: int
    r_d2: float  # R_d squared
    r_c2: float  # R_c squared
    r_b: int  # half side of the bearing table
    rule: int  # collision rule: 0 none, 1 the paper's, 2 the joint one
    disc: np.ndarray  # the sensing disc's padded flat offsets
    inside_p: np.ndarray  # padded flat: inside the area
    d32: np.float32  # P(z = 1 | target)
    f32: np.float32  # P(z = 1 | empty)


class BeliefArrays(NamedTuple):
    """The core's belief arrays and the constants of their update (``sim_bridge.beliefs.Beliefs``)."""

    cnt: np.ndarray  # (B, N, N, P) packed counts: holder i's copy of source j's own
    tot: np.ndarray  # (B, N, P) packed totals
    logodds: np.ndarray  # (B, N, P) float32 beliefs T
    lut: np.ndarray  # belief and uncertainty of every count pair below LUT
    decl_start: np.ndarray
    target_flat: np.ndarray
    crossed: np.ndarray
    n_declared: np.ndarray
    n_unresolved: np.ndarray
    eta_sum: np.ndarray
    thr: np.float32
    true_only: bool  # rewards count crossings on true targets only
    count_unresolved: bool  # the field protocol reads n_unresolved
    q_hit: np.float32
    q_miss: np.float32
    neg_beta: np.float32


class Motion(NamedTuple):
    """Where the vehicles are and how they may move."""

    pos: np.ndarray
    head: np.ndarray
    mask: np.ndarray
    steps: np.ndarray  # (B,) steps taken
    obst: np.ndarray
    contact_prev: np.ndarray
    circ: np.ndarray
    bearing: np.ndarray
    dxy: np.ndarray
    free_pat: np.ndarray
    inside_pat: np.ndarray
    bits: np.ndarray


class Outputs(NamedTuple):
    """What ``step`` writes for its caller."""

    taken: np.ndarray
    overridden: np.ndarray
    hit: np.ndarray
    centre: np.ndarray
    eta_sensed: np.ndarray


class Work(NamedTuple):
    """Scratch buffers, reused from call to call."""

    cells: np.ndarray
    inc: np.ndarray
    all_cells: np.ndarray
    deta: np.ndarray
    changed: np.ndarray
    delta: np.ndarray
    touched: np.ndarray
    c_new: np.ndarray
    c_old: np.ndarray
    contact: np.ndarray
    sink: np.ndarray


class RewardWeights(NamedTuple):
    """``RewardConfig``'s weights, as floats."""

    beta_1: float
    beta_2: float
    beta_3: float
    beta_4: float
    beta_omega: float
    penalty: float
    gamma_1: float
    gamma_2: float
    k_1: float
    k_2: float
    on_failure: float
    own: float


class FinishGeometry(NamedTuple):
    """What ``finish`` needs beyond ``step``'s: the o-map, the rewards, the masks' tables."""

    o_off: np.ndarray
    o_dist: np.ndarray
    obst_only: np.ndarray
    r_o: int
    cells_n: float
    k_max: int
    rewards: RewardWeights
    target_idx: np.ndarray
    inside_p: np.ndarray
    free_pat: np.ndarray
    inside_pat: np.ndarray
    mask_table: np.ndarray
    bits: np.ndarray


class Finish(NamedTuple):
    """The outcome arrays ``finish`` writes."""

    eta_prev: np.ndarray
    traj: np.ndarray
    eta_hist: np.ndarray
    found_step: np.ndarray
    exact: np.ndarray
    collided: np.ndarray
    done: np.ndarray
    reward: np.ndarray
    ended: np.ndarray


class ObsGeometry(NamedTuple):
    """What the observation kernel needs of the area and the windows."""

    pad: int
    wp: int  # padded width
    w_off: np.ndarray  # the w-window's padded flat offsets
    o_off: np.ndarray  # the o-window's padded flat offsets
    r_c2: float  # R_c squared
    r_d2: float  # R_d squared
    half_c: int  # half side of the c-map
    half_d: int  # half side of the d-map
    gauss: np.ndarray  # the c-map's Gaussian patch per relative position
