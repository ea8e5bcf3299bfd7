"""Rewards for translations: from the environment (the composed policy's rollouts) or from
logic (equivalence with the true expression, the paper's "perfect feedback")."""

from __future__ import annotations

import numpy as np

from goalgebra.core.algebra import AlgebraError, Expr, equivalent, parse
from goalgebra.core.rollout import RoomBatch
from goalgebra.values.compose import ComposedPolicy, ValueFunctions

INVALID = -1.0  # a syntactically invalid expression
SUCCESS, FAILURE = 1.0, -2.0  # per rollout: target picked / not within 50 steps
EQUIVALENT, DIFFERENT = 1.0, -1.0


def logic_reward(text: str, truth: str | Expr) -> float:
    try:
        return EQUIVALENT if equivalent(parse(text), truth) else DIFFERENT
    except AlgebraError:
        return INVALID


def env_reward(text: str, truth: str | Expr, values: ValueFunctions, rooms: RoomBatch,
               episodes: int = 50, seed: int = 0) -> float:
    """Mean over ``episodes`` rooms of the true task of +1 (an object the task accepts was
    picked up) and -2 (anything else), acting on the composed value function of ``text``."""
    try:
        expr = parse(text)
    except AlgebraError:
        return INVALID
    results = rooms.run(ComposedPolicy(values, expr), truth, episodes, seed)
    return float(np.mean([SUCCESS if e.success else FAILURE for e in results]))
