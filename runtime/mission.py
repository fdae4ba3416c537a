"""Mission configuration and the named scenarios (docs/model.md).

Every constant of the mission model lives in :class:`MissionConfig`; the defaults are those of docs/model.md.
Episode ``e`` of a scenario is seeded from the scenario's name and ``e`` (:func:`episode_seed`),
so that every policy meets the same episodes.
"""

from __future__ import annotations

import dataclasses
import functools
import zlib
from dataclasses import dataclass, field

import numpy as np

from runtime import area as areas
from runtime.belief import SensorModel
from runtime.completion import Completion
from runtime.fusion import FUSION_MODES
from runtime.observe import ObsSpec

PROTOCOLS = ("paper", "field")
FIELD_RULES = ("station", "resolved", "count")
COLLISION_RULES = ("joint", "paper")


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward terms."""

    beta_1: float = 0.5
    """r_t1: per cell whose P crossed p_bar upward this step."""
    beta_2: float = 5.0
    """r_t2: to every vehicle at the end of an episode in which every target was declared."""
    beta_3: float = 0.01
    """r_c: weight of the time reward."""
    gamma_1: float = 1.0
    """r_c: extra slope before k_1."""
    gamma_2: float = 1.0
    """r_c: extra slope before k_2."""
    k_1: int = 300
    """r_c: first segmentation point (steps)."""
    k_2: int = 150
    """r_c: second segmentation point (steps)."""
    beta_4: float = 1.0
    """r_g: weight of the relative drop of the vehicle's global uncertainty."""
    beta_omega: float = 100.0
    """r_o: divisor of the obstacle-closeness penalty."""
    collision_penalty: float = 10.0
    """Subtracted from a vehicle that collides."""
    time_reward_on_failure: bool = False
    """Pay r_c also on episodes that end without finding every target (the literal eq. 14)."""
    true_targets_only: bool = False
    """r_t1 counts only declared cells that hold a target (training knows the truth): the
    paper's r_t1 pays for false alarms as well, so a detour to a doubtful cell earns the same
    whether or not anything is there."""
    guide_own: bool = False
    """r_g on the drop the vehicle's own sensing makes this step, not what fusion brings: under
    evidence fusion a boat within R_c of others takes in their scans every step, so the paper's
    r_g pays for staying near them (``train --own-uncertainty-reward``)."""


@dataclass(frozen=True)
class MissionConfig:
    """One mission: area, swarm, targets, sensing, fusion, termination and rewards."""

    name: str = "custom"
    """Scenario name; seeds its episodes."""
    area: str = ""
    """A compiled chart area (runtime/area.py; ``usv-swarm chart`` makes one from GeoJSON or a
    QGroundControl .plan): its water cells are the area, everything else is charted obstacle,
    and width and height must be its own. Empty: the whole width x height rectangle is water."""
    width: int = 100
    """Area width L in cells (x, east)."""
    height: int = 100
    """Area height W in cells (y, south)."""
    n_vehicles: int = 5
    """N, the number of vehicles."""
    n_targets: int = 2
    """m, the number of targets."""
    n_obstacles: int = 0
    """Number of rectangular obstacles."""
    obstacle_min: int = 2
    """Smallest obstacle side, cells."""
    obstacle_max: int = 5
    """Largest obstacle side, cells."""
    turn_limit: int = 1
    """theta_max in steps of 45 degrees."""
    k_max: int = 500
    """Step limit of an episode."""
    fusion: str = "evidence"
    """Map fusion: 'evidence' (exact, no double counting; every command's default and the
    results' in docs/results.md) or 'consensus' (the paper's eq. 7: ``reproduce`` runs it for
    the paper's tables unless told otherwise)."""
    protocol: str = "paper"
    """Termination: 'paper' (ground truth: all targets declared) or 'field' (belief only)."""
    field_rule: str = "station"
    """Field completion: 'station' = the completion test (runtime/completion.py: both error
    probabilities within max_false / max_missed) on the ground station's map, all the vehicles'
    own observations summed (runtime/stationmap.py); 'resolved' = every cell but
    field_tolerance resolved at p_bar in one vehicle's map; 'count' = that, with exactly
    n_targets cells declared."""
    field_tolerance: float = 0.005
    """The 'resolved' and 'count' rules tolerate this fraction of the area's cells still
    unresolved at p_bar (50 of 100 x 100); 0 = every cell decided."""
    max_false: float = 0.01
    """Field completion: at most this probability that a declared cell holds no target."""
    max_missed: float = 0.01
    """Field completion: at most this probability that a target is left undeclared."""
    expected_targets: float = 0.0
    """The prior: targets expected in the area (each cell independently), for the completion
    test; 0 = n_targets. The simulator still places exactly n_targets."""
    avoidance: bool = True
    """Apply the collision rule over the policy where vehicles come close."""
    collision_rule: str = "joint"
    """'joint': the vehicles at risk resolved together, COLREGs where the grid allows, never a
    shared cell or a swap (runtime.avoid.joint_headings); 'paper': the paper's eq. 8-9, each
    vehicle's escape alone within R_d (for reproducing its tables)."""
    safety_filter: bool = True
    """Mask headings that enter a known obstacle cell (obstacles within R_o are sensed)."""
    sensor: SensorModel = field(default_factory=SensorModel)
    """Sonar model and decision thresholds."""
    obs: ObsSpec = field(default_factory=ObsSpec)
    """Radii R_s, R_c, R_o, R_d and the observation layout."""
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """Reward weights."""

    def __post_init__(self) -> None:
        checks = [
            (
                self.width >= 4 and self.height >= 4,
                f"area must be at least 4 x 4, got {self.width} x {self.height}",
            ),
            (self.n_vehicles >= 1, f"n_vehicles must be >= 1, got {self.n_vehicles}"),
            (self.n_targets >= 1, f"n_targets must be >= 1, got {self.n_targets}"),
            (self.n_obstacles >= 0, f"n_obstacles must be >= 0, got {self.n_obstacles}"),
            (1 <= self.obstacle_min <= self.obstacle_max, "need 1 <= obstacle_min <= obstacle_max"),
            (1 <= self.turn_limit <= 4, f"turn_limit must be 1..4, got {self.turn_limit}"),
            (self.k_max >= 1, f"k_max must be >= 1, got {self.k_max}"),
            (
                0.0 <= self.field_tolerance < 1.0,
                f"field_tolerance must lie in [0, 1), got {self.field_tolerance}",
            ),
            (0.0 < self.max_false < 0.5, f"max_false must lie in (0, 0.5), got {self.max_false}"),
            (0.0 < self.max_missed < 0.5, f"max_missed must lie in (0, 0.5), got {self.max_missed}"),
            (
                0.0 <= self.expected_targets < self.cells,
                f"expected_targets must lie in [0, cells), got {self.expected_targets}",
            ),
            (self.fusion in FUSION_MODES, f"fusion must be one of {FUSION_MODES}, got {self.fusion!r}"),
            (self.protocol in PROTOCOLS, f"protocol must be one of {PROTOCOLS}, got {self.protocol!r}"),
            (
                self.collision_rule in COLLISION_RULES,
                f"collision_rule must be one of {COLLISION_RULES}, got {self.collision_rule!r}",
            ),
            (
                self.field_rule in FIELD_RULES,
                f"field_rule must be one of {FIELD_RULES}, got {self.field_rule!r}",
            ),
            (
                self.n_targets + self.n_vehicles < self.cells // 4,
                "too many targets and vehicles for the area",
            ),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(msg)
        _ = self.chart  # a bad area file fails here, at the entry point

    @functools.cached_property
    def chart(self) -> areas.Area | None:
        """The compiled chart area, or None for a rectangle mission."""
        if not self.area:
            return None
        a = areas.load(self.area)
        if (a.width, a.height) != (self.width, self.height):
            raise ValueError(
                f"{self.area}: the area is {a.width} x {a.height} cells, the mission {self.width} x {self.height}"
            )
        return a

    @functools.cached_property
    def water(self) -> np.ndarray:
        """(H, W) bool: the cells of the area (all of the rectangle without a chart)."""
        chart = self.chart
        return np.ones((self.height, self.width), dtype=bool) if chart is None else chart.water

    @functools.cached_property
    def density(self) -> np.ndarray | None:
        """(H, W): where a target is, summing to 1 over the area (a chart's datums); None:
        uniform over the area."""
        return None if self.chart is None else self.chart.density()

    @property
    def cells(self) -> int:
        """Cells of the area: what the completion test counts."""
        return int(self.water.sum())

    @functools.cached_property
    def completion(self) -> Completion:
        """The field protocol's completion test at this mission's stated confidence."""
        return Completion.of(
            self.expected_targets or float(self.n_targets),
            self.cells,
            self.max_false,
            self.max_missed,
            self.density,
        )

    def replace(self, **changes: object) -> MissionConfig:
        return dataclasses.replace(self, **changes)


def _paper(name: str, n: int, m: int, obstacles: int) -> MissionConfig:
    return MissionConfig(name=name, n_vehicles=n, n_targets=m, n_obstacles=obstacles)


SCENARIOS: dict[str, MissionConfig] = {
    "small": MissionConfig(
        name="small", width=32, height=32, n_vehicles=3, n_targets=2, n_obstacles=2, k_max=300
    ),
    "paper-t1": _paper("paper-t1", 3, 2, 1),
    "paper-t2": _paper("paper-t2", 4, 2, 1),
    "paper-t3": _paper("paper-t3", 5, 2, 1),
    "paper-t4": _paper("paper-t4", 5, 3, 2),
    "paper-t5": _paper("paper-t5", 5, 3, 3),
    "paper-t6": _paper("paper-t6", 5, 3, 4),
    "paper-c2": _paper("paper-c2", 5, 2, 0),
    "paper-c3": _paper("paper-c3", 5, 3, 0),
    "paper-c4": _paper("paper-c4", 5, 4, 0),
}
DEFAULT_SCENARIO = "small"


FIELD_STEPS = 2
"""Under the field protocol a scenario's step limit is this many times its paper ``k_max``
(unless ``k_max`` is given): the mission ends when the swarm is sure, and at three boats on
100 x 100 one sweep and the confirmations take more than the paper's 500 steps."""


def scenario(name: str, **overrides: object) -> MissionConfig:
    """The named scenario, with field overrides; a clear error for an unknown name."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    base = SCENARIOS[name]
    if overrides.get("protocol") == "field" and "k_max" not in overrides:
        overrides = {**overrides, "k_max": FIELD_STEPS * base.k_max}
    return base.replace(**overrides) if overrides else base


CHART_STEPS = 1000
"""A chart mission's step limit unless given: chart missions end by the field rule, which needs
about twice a sweep (docs/results.md, "Field completion")."""


def chart_mission(path: str, **overrides: object) -> MissionConfig:
    """The mission of a compiled chart area (runtime/area.py): its size, name, boats and targets,
    no random obstacles (the chart has its own), with field overrides."""
    a = areas.load(str(path))
    base = {
        "name": a.name,
        "area": str(path),
        "width": a.width,
        "height": a.height,
        "n_vehicles": a.vehicles,
        "n_targets": a.targets,
        "n_obstacles": 0,
        "k_max": CHART_STEPS,
    }
    return MissionConfig(**{**base, **overrides})


def episode_seed(name: str, episode: int) -> np.random.SeedSequence:
    """The seed of episode ``episode`` of scenario ``name``: stable across runs and machines."""
    return np.random.SeedSequence([zlib.crc32(name.encode()), int(episode)])


def episode_generator(name: str, episode: int) -> np.random.Generator:
    """The generator an episode's world is drawn from (the first of ``episode_seed``'s two
    children; the second drives the policies)."""
    return np.random.default_rng(episode_seed(name, episode).spawn(2)[0])


def draw_obstacles(cfg: MissionConfig, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool: the episode's obstacles, axis-aligned rectangles of sides
    ``obstacle_min..obstacle_max`` fully inside the area (overlaps allowed). They are the first
    draws of the episode's generator, so the chart of an episode is known without its targets.
    A chart mission's cells outside its water are obstacles too."""
    w, h = cfg.width, cfg.height
    obstacles = ~cfg.water
    for _ in range(cfg.n_obstacles):
        sx, sy = rng.integers(cfg.obstacle_min, cfg.obstacle_max + 1, size=2)
        sx, sy = min(sx, w), min(sy, h)
        x0 = rng.integers(0, w - sx + 1)
        y0 = rng.integers(0, h - sy + 1)
        obstacles[y0 : y0 + sy, x0 : x0 + sx] = True
    return obstacles


def charted_obstacles(cfg: MissionConfig, episode: int) -> np.ndarray:
    """The obstacles on the chart of ``cfg``'s episode ``episode``: what a bridge fences off
    and what the simulator's world holds, from the boat's side (no ground truth of targets)."""
    return draw_obstacles(cfg, episode_generator(cfg.name, episode))
