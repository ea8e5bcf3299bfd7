"""Value-function interface, composition over the parse tree, and the composed policy.

A value-function set maps a batch of observations to ``{name: Q [batch, goals, actions]}`` for
the names in ``VALUE_FUNCTIONS`` (9 primitives, MAX, MIN). Composition follows the Boolean task
algebra of Nangue Tasse et al. (2020): OR = max, AND = min, NOT = (Q_MAX + Q_MIN) - Q.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Protocol

import numpy as np
import torch

from goalgebra.core.algebra import And, Expr, Not, Or, Prim, as_expr
from goalgebra.core.env import noop_actions


class ValueFunctions(Protocol):
    obs_type: str  # the observations read (``env.OBS_TYPES``); optional: symbolic ones let
    # the policy mask the actions that change nothing

    def __call__(self, obs: np.ndarray, present: np.ndarray | None = None,
                 names: Collection[str] | None = None) -> Mapping[str, torch.Tensor]:
        """Q ``[B, goals, actions]`` per name (at least those in ``names``, given); given
        ``present [B, goals]``, the values at goals not present may be any finite number (a
        policy masks them out)."""
        ...


def value_names(expr: Expr) -> frozenset[str]:
    """The value functions ``compose(expr, .)`` reads."""
    match expr:
        case Prim(name):
            return frozenset([name])
        case Not(arg):
            return value_names(arg) | {"MAX", "MIN"}
        case And(left, right) | Or(left, right):
            return value_names(left) | value_names(right)
    raise TypeError(f"not an expression: {expr!r}")


def compose(expr: Expr, q: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """The value function of ``expr`` from those of the primitives, MAX and MIN."""
    match expr:
        case Prim(name):
            return q[name]
        case Not(arg):
            return q["MAX"] + q["MIN"] - compose(arg, q)
        case And(left, right):
            return torch.minimum(compose(left, q), compose(right, q))
        case Or(left, right):
            return torch.maximum(compose(left, q), compose(right, q))
    raise TypeError(f"not an expression: {expr!r}")


def greedy_actions(q: torch.Tensor, goals_present: torch.Tensor | np.ndarray,
                   noops: np.ndarray | None = None) -> torch.Tensor:
    """pi(s) = argmax_a max_g Q(s, g, a) over the goals present in the room, ``[B]``, and,
    given ``noops [B, actions]``, over the actions that change the room.

    Without the goal mask the max over goals can chase an object that is not there. Without
    the action mask a learned Q whose error exceeds a no-op's gap ((1 - gamma) V(s) - r_step,
    ~0.1-0.2 here) repeats that no-op until the episode times out; the exact policy is the
    same either way (a no-op is never optimal).
    """
    present = torch.as_tensor(goals_present, dtype=torch.bool, device=q.device)
    masked = q.masked_fill(~present[:, :, None], float("-inf"))
    if noops is not None:
        masked = masked.masked_fill(torch.as_tensor(noops, device=q.device)[:, None, :],
                                    float("-inf"))
    return masked.amax(dim=1).argmax(dim=1)


def sees_rooms(values: ValueFunctions) -> bool:
    """Whether ``values`` read symbolic observations, where ``env.noop_actions`` applies."""
    return getattr(values, "obs_type", None) == "symbolic"


class ComposedPolicy:
    """Acts greedily on the composed value function of a task, among the actions that change
    the room (``mask_noops``, where the values read symbolic observations)."""

    def __init__(self, values: ValueFunctions, task: str | Expr, mask_noops: bool = True):
        self.values = values
        self.expr = as_expr(task)
        self.names = value_names(self.expr)
        self.mask_noops = mask_noops and sees_rooms(values)

    def noops(self, obs: np.ndarray) -> np.ndarray | None:
        return noop_actions(obs) if self.mask_noops else None

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, goals_present: np.ndarray) -> np.ndarray:
        q = compose(self.expr, self.values(obs, goals_present, self.names))
        return greedy_actions(q, goals_present, self.noops(obs)).cpu().numpy()

    @staticmethod
    def join(policies: Sequence[ComposedPolicy]) -> Callable:
        """Act for several composed policies at once, row by row (``RoomBatch.run_jobs``): one
        pass of each set of value functions for the whole batch."""
        masks_noops = np.array([p.mask_noops for p in policies])
        names: dict[int, frozenset[str]] = {}  # id(values) -> what the policies read of them
        for p in policies:
            names[id(p.values)] = names.get(id(p.values), frozenset()) | p.names

        @torch.no_grad()
        def act(obs: np.ndarray, present: np.ndarray, job: np.ndarray) -> np.ndarray:
            if (job == job[0]).all():  # one job this step (run_jobs runs them one by one)
                return policies[int(job[0])](obs, present)
            order = np.argsort(job, kind="stable")  # each job's rows a slice: views, no copies
            obs, present, job = obs[order], present[order], job[order]
            passes = {key: values(obs, present, names[key]) for key, values in
                      {id(p.values): p.values for p in policies}.items()}
            jobs, starts = np.unique(job, return_index=True)
            bounds = zip(jobs.tolist(), starts.tolist(), [*starts[1:].tolist(), len(job)],
                         strict=True)
            q = torch.cat([compose(policies[j].expr,
                                   {name: passes[id(policies[j].values)][name][start:end]
                                    for name in policies[j].names})
                           for j, start, end in bounds])
            masked = masks_noops[job]
            noops = noop_actions(obs) & masked[:, None] if masked.any() else None
            actions = np.empty(len(job), dtype=np.int64)
            actions[order] = greedy_actions(q, present, noops).cpu().numpy()
            return actions
        return act


def act_out(policy: ComposedPolicy, env, seed: int, frames: bool = False) -> dict:
    """One episode of ``policy`` in ``env`` (a ``PickUpObjEnv`` whose task is the policy's):
    the room's mission, steps taken, success, the goal picked up (``NO_GOAL``: none) and, with
    ``frames``, the rendered frames from the start."""
    obs, info = env.reset(seed=seed)
    result = {"mission": info["mission"], "frames": []}

    def snap() -> None:
        if frames:
            result["frames"].append(env.get_frame(highlight=False, tile_size=32))
    snap()
    steps, done = 0, False
    while not done:
        action = int(policy(obs[None], info["goals_present"][None])[0])
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        done = terminated or truncated
        snap()
    return {**result, "steps": steps, "success": bool(info["success"]), "goal": info["goal"]}
