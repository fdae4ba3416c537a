"""The policies by name: the one module that imports every policy.

The policy modules import only :mod:`runtime.policies.base` (and each other where one builds on
another), so the imports run one way: ``base`` <- policies <- ``registry``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from runtime.policies.base import POLICY_NAMES, Policy, RandomPolicy
from runtime.policies.coverage import CoveragePolicy
from runtime.policies.finish import FinishPolicy
from runtime.policies.lawnmower import LawnmowerPolicy
from runtime.policies.lookagain import LookAgainPolicy
from runtime.policies.onnx import OnnxPolicy, model_kind, open_model
from runtime.policies.onnx_options import OnnxOptionPolicy
from runtime.policies.options import GreedyOptionPolicy
from runtime.policies.probsweep import ProbabilitySweepPolicy
from runtime.policies.revisit import RevisitPolicy


def onnx_policy(model: str | Path | None = None, **kwargs: object) -> Policy:
    """The ``ddqn`` policy: an exported network over headings or over options, whichever the
    model file holds (its ``policy_kind``)."""
    opened = open_model(model)
    cls = OnnxOptionPolicy if model_kind(opened[2]) == "options" else OnnxPolicy
    return cls(model, opened=opened, **kwargs)


REGISTRY: dict[str, Callable[..., Policy]] = {
    "random": RandomPolicy,
    "coverage": CoveragePolicy,
    "lawnmower": LawnmowerPolicy,
    "lookagain": LookAgainPolicy,
    "revisit": RevisitPolicy,
    "finish": FinishPolicy,
    "probsweep": ProbabilitySweepPolicy,
    "greedy": GreedyOptionPolicy,
    "ddqn": onnx_policy,
}
if tuple(REGISTRY) != POLICY_NAMES:  # the CLI's help lists POLICY_NAMES without importing this
    raise ImportError(
        f"runtime.policies.base.POLICY_NAMES {POLICY_NAMES} != the registry's {tuple(REGISTRY)}"
    )


def make_policy(name: str, **kwargs: object) -> Policy:
    """The policy called ``name``; a clear error for an unknown one."""
    if name not in REGISTRY:
        raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(REGISTRY)}")
    return REGISTRY[name](**kwargs)
