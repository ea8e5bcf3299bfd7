"""Rewards for translations: from the environment (the composed policy's rollouts) or from
logic (equivalence with the true expression, the paper's "perfect feedback")."""

from __future__ import annotations

import contextlib

import numpy as np

from goalgebra.core.algebra import AlgebraError, Expr, equivalent, parse
from goalgebra.core.rollout import RoomBatch, joint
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
    return env_rewards([text], truth, values, rooms, episodes, seed)[0]


def env_rewards(texts: list[str], truth: str | Expr, values: ValueFunctions, rooms: RoomBatch,
                episodes: int = 50, seed: int = 0) -> list[float]:
    """``env_reward`` of each text, every text rolled out in the same rooms and all of them
    in one batch (``RoomBatch.run_jobs``): one pass of the values a step for all the texts."""
    policies = {}
    for text in dict.fromkeys(texts):
        with contextlib.suppress(AlgebraError):  # an invalid text scores INVALID
            policies[text] = ComposedPolicy(values, parse(text))
    reward = {text: INVALID for text in texts}
    if policies:
        runs = rooms.run_jobs(joint(list(policies.values())), [truth] * len(policies), episodes,
                              seed)
        for text, results in zip(policies, runs, strict=True):
            reward[text] = float(np.mean([SUCCESS if e.success else FAILURE for e in results]))
    return [reward[text] for text in texts]
