"""A network over options made by hand, exported: a model whose choices depend on its input.

An untrained network's values hardly move with its input (it takes one option everywhere);
this one's goal-option values are the option input's gain block and the rule option's a
constant plus a term in the nearest other boat's goal, and a goal option loses value where the
others have looked along it: it flies towards need, falls back on the finish rule where little
is left, and chooses by what it hears of the others' goals and poses.
"""

from pathlib import Path

import torch

from runtime.option_input import input_parts
from runtime.options import OPTIONS, RULE_OPTION
from trainer.options_config import OptionTrainConfig
from trainer.options_ddqn import new_network, save

RULE_VALUE = 0.4
"""The rule option's value where no other boat's goal is east or west of this one."""
GOAL_WEIGHT = 1.0
"""The rule option's value per unit of the nearest other goal's x offset (over the area's side)."""
COVER_WEIGHT = 0.3
"""A goal option's value lost where the others have looked at all of its windows."""


def gain_network(
    tc: OptionTrainConfig,
    rule_value: float = RULE_VALUE,
    goal_weight: float = GOAL_WEIGHT,
    cover_weight: float = COVER_WEIGHT,
) -> torch.nn.Module:
    q = new_network(tc)
    parts = input_parts(tc.mission(tc.scenarios[0]).obs.size)
    first, second, last = q.net[0], q.net[2], q.net[-1]
    with torch.no_grad():
        for layer in (first, second, last):
            layer.weight.zero_()
            layer.bias.zero_()
        for k in range(OPTIONS):
            first.weight[k, parts["gain"].start + k] = 1.0
            second.weight[k, k] = 1.0
            last.weight[k, k] = 1.0
        last.weight[RULE_OPTION].zero_()
        last.bias[RULE_OPTION] = rule_value
        # the rule option's value moves with where the nearest other boat's goal lies east or
        # west of this one: the choice depends on the goals the poses relay
        dx = parts["others"].start + 3  # the nearest other's goal, x
        first.weight[OPTIONS, dx], first.weight[OPTIONS + 1, dx] = 1.0, -1.0
        second.weight[OPTIONS, OPTIONS], second.weight[OPTIONS + 1, OPTIONS + 1] = 1.0, 1.0
        last.weight[RULE_OPTION, OPTIONS], last.weight[RULE_OPTION, OPTIONS + 1] = goal_weight, -goal_weight
        # a goal option is worth less where others have looked along it
        for k in range(OPTIONS):
            u = OPTIONS + 2 + k
            first.weight[u, parts["cover"].start + k] = 1.0
            second.weight[u, u] = 1.0
            last.weight[k, u] = -cover_weight if k != RULE_OPTION else 0.0
    return q.eval()


def gain_checkpoint(path: Path, **config: object) -> tuple[OptionTrainConfig, torch.nn.Module]:
    """Write a checkpoint of :func:`gain_network` for the small scenario to ``path``."""
    tc = OptionTrainConfig(scenarios=("small",), hidden=64, **config)
    q = gain_network(tc)
    save(path, q, q, torch.optim.Adam(q.parameters()), tc, {"decisions": 0, "grad_steps": 0, "episode": 0})
    return tc, q
