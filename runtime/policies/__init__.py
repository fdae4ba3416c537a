"""Policies behind one interface: a :class:`~runtime.policies.base.Situation` in, headings out.

The simulator, the evaluation, the trainer's comparisons and the on-board agent all call
``policy.act(situation)``; the collision rule and the action masks are applied around it.
"""

from runtime.policies.base import BASELINES, Policy, Situation, make_policy

__all__ = ["BASELINES", "Policy", "Situation", "make_policy"]
