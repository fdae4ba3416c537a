"""The configuration of a Double-DQN run over options (``trainer.options_ddqn``), without torch.

Its defaults are the recipe ``usv-swarm train-options`` runs, and the command's options are
made from its fields and their docstrings (``trainer.train_commands``), so the two cannot
drift apart.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from runtime.mission import MissionConfig, scenario


@dataclass
class OptionTrainConfig:
    """Everything a run depends on; saved beside every checkpoint."""

    scenarios: tuple[str, ...] = ("paper-c2",)
    """Training scenarios, one batched core each, stepped together."""
    num_envs: int = 16
    """Episodes per scenario stepped at once."""
    total_decisions: int = 500_000
    """Option transitions to collect."""
    learning_rate: float = 2.5e-4
    """Adam learning rate."""
    buffer_size: int = 200_000
    """Replay capacity, transitions."""
    batch_size: int = 256
    """Transitions per gradient step."""
    gamma: float = 0.995
    """Discount per step; a transition of ``tau`` steps is discounted ``gamma ** tau``."""
    target_every: int = 1000
    """Gradient steps between copies of the online network into the target network."""
    start_e: float = 0.3
    """Exploration rate at the start."""
    end_e: float = 0.03
    """Exploration rate after ``exploration_fraction`` of the run."""
    exploration_fraction: float = 0.5
    """Share of the run over which the exploration rate falls linearly."""
    learning_starts: int = 5000
    """Transitions stored before the first gradient step."""
    decisions_per_update: int = 4
    """Transitions collected per gradient step."""
    hidden: int = 256
    """Width of the network's two hidden layers."""
    rule_margin: float = 3.0
    """Every goal option's output bias starts this far below the rule option's: the untrained
    greedy network flies the finish rule, and a goal option is taken greedily only where its
    learned value rises above the rule's. The margin is larger than a whole mission's return
    (about -2), so the untried options start pessimistic: with the goal options' bias at 0 and
    the rule's at +1, training pulled the rule's value down to its true, negative one while
    the rarely tried options kept theirs, and within 50 000 transitions the greedy network
    left the rule everywhere and no longer completed a mission in 1000 steps."""
    deviation_margin: float = 0.05
    """A goal option is chosen (greedily, and in the Double-DQN target) only where its value
    exceeds the rule option's by more than this (5 steps of the team's time): with no margin
    the network's values for the goal options rose to the rule's within 50 000 transitions,
    their gaps (median 0.015 between the best two options) below the noise of the fit, and the
    greedy network took the rule at 10 % of its decisions and completed no mission in 1000
    steps."""
    step_cost: float = 0.01
    """Team reward per step until done (a 300-step mission costs 3)."""
    shaping: float = 0.5
    """Weight of the potential on what the completion test still needs."""
    wrong_cost: float = 2.0
    """Cost of completing with a wrong declared set."""
    collision_cost: float = 2.0
    """Cost of a collision."""
    eval_every: int = 50_000
    """Transitions between evaluations (0: none)."""
    eval_episodes: int = 32
    """Tuning episodes per evaluation, of the first scenario."""
    seed: int = 1
    """Seeds the network, exploration and the training episodes."""
    threads: int = 2
    """Torch threads."""

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise ValueError("need at least one training scenario")
        for name in self.scenarios:
            scenario(name)  # an unknown name: one clear error here
        if min(self.num_envs, self.total_decisions, self.batch_size, self.target_every) < 1:
            raise ValueError("num_envs, total_decisions, batch_size and target_every must be >= 1")
        if not 0 < self.gamma <= 1 or not 0 <= self.end_e <= self.start_e <= 1:
            raise ValueError("need 0 < gamma <= 1 and 0 <= end_e <= start_e <= 1")
        if (
            min(
                self.step_cost,
                self.shaping,
                self.wrong_cost,
                self.collision_cost,
                self.rule_margin,
                self.deviation_margin,
            )
            < 0
        ):
            raise ValueError("step_cost, shaping, wrong_cost, collision_cost and the margins must be >= 0")

    def mission(self, name: str) -> MissionConfig:
        """A training mission: the field protocol, the multi-scale view."""
        base = scenario(name, protocol="field")
        return base.replace(obs=dataclasses.replace(base.obs, multiscale=True))
