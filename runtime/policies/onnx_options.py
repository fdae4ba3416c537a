"""An exported Double DQN over options under onnxruntime: a vehicle's next option, no torch.

The model's graph takes the rows of :func:`runtime.option_input.option_input` as ``obs`` and
the offered options as ``action_mask`` and returns ``q`` (one value per option) and
``action``: the best offered option once every goal option's value is lowered by the run's
``deviation_margin`` (in the graph, so that the boat chooses as the trainer evaluated). The
vehicle flies the option until it ends (:class:`runtime.policies.options.OptionPolicy`: the
agent process holds it between decisions). The model's metadata carries the observation
contract of ``runtime.policies.onnx`` and the option contract
(:func:`runtime.option_input.option_contract`); a model whose either contract differs from
this runtime's is refused with one message naming the differences.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import runtime.option_input as option_input  # a module: it imports runtime.policies.base
from runtime.belief import SensorModel
from runtime.observe import ObsSpec
from runtime.policies.base import Situation
from runtime.policies.onnx import Opened, check_contract, load_model
from runtime.policies.options import OptionPolicy

CONTRACT_KEY = "option_contract"
"""The metadata key of the option contract."""


def check_options(meta: dict[str, str], spec: ObsSpec) -> None:
    """Raise ValueError naming every difference between a model's option contract and this
    runtime's for observations of ``spec``."""
    try:
        theirs = json.loads(meta.get(CONTRACT_KEY, "") or "{}")
    except json.JSONDecodeError:
        theirs = {}
    ours = option_input.option_contract(spec.size)
    problems = [
        f"{k} = {theirs.get(k)!r} in the model, {v!r} here" for k, v in ours.items() if theirs.get(k) != v
    ]
    if problems:
        raise ValueError("model's options do not match this runtime: " + "; ".join(problems))


class OnnxOptionPolicy(OptionPolicy):
    """The exported network's choice among the offered options (module docstring)."""

    name = "ddqn"

    def __init__(
        self,
        model: str | Path | None = None,
        spec: ObsSpec | None = None,
        sensor: SensorModel | None = None,
        fusion: str | None = None,
        opened: Opened | None = None,
    ) -> None:
        super().__init__()
        self.path, self.session, self.meta, self.spec = load_model(
            model, "options", spec, sensor, fusion, opened
        )
        check_options(self.meta, self.spec)
        self._checked: tuple | None = None

    def choose(self, s: Situation, rows: np.ndarray, goals: np.ndarray, available: np.ndarray) -> np.ndarray:
        key = (s.spec, s.sensor)
        if self._checked != key:  # the situation's configuration must match the model too
            check_contract(self.meta, s.spec, s.sensor, None)
            check_options(self.meta, s.spec)
            self._checked = key
        x = option_input.option_input(s, rows, s.policy_input()[rows], goals, available)
        mask = np.ascontiguousarray(available, dtype=bool)
        (action,) = self.session.run(["action"], {"obs": x, "action_mask": mask})
        return action.astype(np.int64)
