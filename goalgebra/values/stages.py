"""Acting on missions in time, zero-shot, from the same 11 value functions.

A reward-machine view: the agent acts on the composed value of the current stage's expression
and moves to the next when a stage is met. Acting greedily on one stage may spend the object a
later stage needs, or end far from it, so ``SequencePolicy`` looks ahead over goals, as Skill
Machines plan over their skills: each goal g the stage accepts is scored by its value plus the
value of the remaining stages from the room after that pickup (the observation is symbolic, so
that room can be built: the object removed, the agent on its cell). ``fewest_steps`` is the
exact planner over layouts, a shortest path through the stages: the upper bound, and the
oracle of the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from minigrid.core.constants import OBJECT_TO_IDX

from goalgebra.core.algebra import NUM_GOALS, goal_mask
from goalgebra.core.env import AGENT_CODE, GOAL_OF_CELL, NO_GOAL, PickUpSeqEnv, noop_actions
from goalgebra.core.rollout import ROOMS, episode_seed
from goalgebra.core.sequences import Stages, as_stages, canonical_sequence, describe_sequence
from goalgebra.values.compose import ValueFunctions, compose, greedy_actions, sees_rooms
from goalgebra.values.exact import _moves

EMPTY = OBJECT_TO_IDX["empty"]


def _accepts(stage) -> np.ndarray:
    mask = goal_mask(stage)
    return np.array([mask >> g & 1 for g in range(NUM_GOALS)], dtype=bool)


def goals_in(obs: np.ndarray) -> np.ndarray:
    """The goals present in symbolic observations ``[N, W, H, 3]``, ``bool [N, NUM_GOALS]``."""
    cells = GOAL_OF_CELL[obs[..., 0], obs[..., 1]].reshape(len(obs), -1)
    present = np.zeros((len(obs), NUM_GOALS + 1), dtype=bool)
    present[np.arange(len(obs))[:, None], cells] = True  # NO_GOAL (-1) lands in the last column
    return present[:, :NUM_GOALS]


def after_pickup(obs: np.ndarray, goal: int) -> np.ndarray:
    """The room after picking up the object of kind ``goal`` nearest the agent: the object gone,
    the agent on its cell, facing the way it came (the larger of the two offsets)."""
    room = obs.copy()
    codes = room[..., 0]
    ax, ay = np.argwhere(codes == AGENT_CODE)[0]
    cells = np.argwhere(GOAL_OF_CELL[codes, room[..., 1]] == goal)
    ox, oy = cells[np.abs(cells - (ax, ay)).sum(axis=1).argmin()]
    dx, dy = int(ox - ax), int(oy - ay)
    direction = (0 if dx > 0 else 2) if abs(dx) >= abs(dy) else (1 if dy > 0 else 3)
    room[ax, ay] = (EMPTY, 0, 0)
    room[ox, oy] = (AGENT_CODE, obs[ax, ay, 1], direction)
    return room


class SequencePolicy:
    """Acts on a sequence's current stage: greedily on its composed value, or (``lookahead``)
    toward the goal whose value plus the remaining stages' value after it is highest.
    Observations must be symbolic for the lookahead (the room after a pickup is built)."""

    def __init__(self, values: ValueFunctions, sequence, lookahead: bool = True,
                 mask_noops: bool = True):
        self.values = values
        self.stages: Stages = as_stages(sequence)
        self.accepts = [_accepts(s) for s in self.stages]
        self.lookahead = lookahead
        self.mask_noops = mask_noops and sees_rooms(values)  # as ComposedPolicy does

    def _plan(self, obs: np.ndarray, stage: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For rooms at ``stage``: (best score [N], its goal [N], the stage's Q [N, G, A])."""
        present = goals_in(obs)
        q = compose(self.stages[stage], self.values(obs, present)).numpy()
        candidates = present & self.accepts[stage]
        score = np.where(candidates, q.max(axis=2), -np.inf)
        if self.lookahead and stage + 1 < len(self.stages) and candidates.any():
            rooms, goals = np.nonzero(candidates)
            after = np.stack([after_pickup(obs[n], g) for n, g in zip(rooms, goals, strict=True)])
            score[rooms, goals] += self._plan(after, stage + 1)[0]
        return score.max(axis=1), score.argmax(axis=1), q

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, goals_present: np.ndarray, stage: np.ndarray
                 ) -> np.ndarray:
        """Actions ``[B]`` for rooms at stages ``stage [B]``."""
        obs, stage = np.asarray(obs), np.asarray(stage)
        actions = np.zeros(len(obs), dtype=np.int64)
        for k in np.unique(stage).tolist():
            rooms = np.flatnonzero(stage == k)
            noops = noop_actions(obs[rooms]) if self.mask_noops else None
            if not self.lookahead:
                q = compose(self.stages[k], self.values(obs[rooms], goals_present[rooms]))
                actions[rooms] = greedy_actions(q, goals_present[rooms], noops).cpu().numpy()
                continue
            if obs.ndim != 4 or obs.shape[-1] != 3:
                raise ValueError("the lookahead needs symbolic observations [B, W, H, 3]")
            best, goal, q = self._plan(obs[rooms], k)
            aimed_q = q[np.arange(len(rooms)), goal]
            aimed = (aimed_q if noops is None else np.where(noops, -np.inf, aimed_q)).argmax(1)
            # no accepted object left (the stage cannot be met): act greedily anyway
            fallback = greedy_actions(torch.from_numpy(q), goals_present[rooms], noops).numpy()
            actions[rooms] = np.where(np.isfinite(best), aimed, fallback)
        return actions


def fewest_steps(obs: np.ndarray, sequence) -> float:
    """The fewest steps that complete every stage from a symbolic observation ``[W, H, 3]``
    (inf when no order of pickups can). Dynamic programming over the stages and the objects
    already picked up; within a stage, Bellman-Ford over the agent's states (cell, direction),
    a pickup ending the stage where the agent stands."""
    stages = as_stages(sequence)
    w, h = obs.shape[:2]
    cell, front, left, right, ahead = _moves(w, h)
    codes = obs[..., 0].ravel()
    goals = GOAL_OF_CELL[obs[..., 0], obs[..., 1]].ravel()
    objects = np.flatnonzero(goals != NO_GOAL)
    accepts = [_accepts(s) for s in stages]
    base_free = (codes == EMPTY) | (codes == AGENT_CODE)
    memo: dict[tuple[int, frozenset], np.ndarray] = {}

    def to_go(stage: int, taken: frozenset) -> np.ndarray:
        """Fewest steps from each state to finish stages ``stage:`` with ``taken`` gone."""
        if stage == len(stages):
            return np.zeros(len(cell))
        key = (stage, taken)
        if key in memo:
            return memo[key]
        free = base_free.copy()
        free[list(taken)] = True
        standing = free[cell]
        dist = np.full(len(cell), np.inf)
        for o in objects:
            if o in taken or not accepts[stage][goals[o]]:
                continue
            faces = standing & (front == o)
            dist = np.where(faces, np.minimum(dist, 1 + to_go(stage + 1, taken | {o})), dist)
        forward = np.where(free[front], ahead, np.arange(len(cell)))
        while True:
            new = np.where(standing, np.minimum(dist, 1 + np.minimum(
                np.minimum(dist[left], dist[right]), dist[forward])), np.inf)
            if not (new < dist).any():
                break
            dist = new
        memo[key] = dist
        return dist

    ax, ay = np.argwhere(obs[..., 0] == AGENT_CODE)[0]
    return float(to_go(0, frozenset())[(ax * h + ay) * 4 + obs[ax, ay, 2]])


# --- episodes in sequential rooms ------------------------------------------------------------


@dataclass(frozen=True)
class SequenceEpisode:
    seed: int
    success: bool
    steps: int
    stages_done: int
    planner_steps: float  # the exact planner's fewest steps from the episode's first state


def run_sequences(policy: SequencePolicy, episodes: int, seed: int = 0, num_envs: int = ROOMS,
                  task=None, **env_kwargs) -> list[SequenceEpisode]:
    """``episodes`` episodes of the policy's sequence in ``PickUpSeqEnv`` rooms stepped together
    (episode i seeded ``episode_seed(seed, i)``), each beside the exact planner's steps. With
    ``task`` the rooms' sequence is that one (a mission's truth, the policy acting on a reading
    of it)."""
    task = canonical_sequence(policy.stages if task is None else task)
    envs = [PickUpSeqEnv(task, **env_kwargs) for _ in range(min(num_envs, episodes))]
    results: list[SequenceEpisode | None] = [None] * episodes
    running: dict[int, tuple[int, np.ndarray, dict, float, int]] = {}
    next_episode = 0

    def start(slot: int) -> None:
        nonlocal next_episode
        if next_episode >= episodes:
            running.pop(slot, None)
            return
        obs, info = envs[slot].reset(seed=episode_seed(seed, next_episode))
        plan = fewest_steps(obs, task) if obs.ndim == 3 and obs.shape[-1] == 3 and \
            obs.shape[0] == envs[slot].width else float("nan")
        running[slot] = (next_episode, obs, info, plan, 0)
        next_episode += 1

    for slot in range(len(envs)):
        start(slot)
    while running:
        slots = list(running)
        obs = np.stack([running[s][1] for s in slots])
        present = np.stack([running[s][2]["goals_present"] for s in slots])
        stage = np.array([running[s][2]["stage"] for s in slots])
        actions = policy(obs, present, stage)
        for slot, action in zip(slots, actions.tolist(), strict=True):
            i, _, _, plan, steps = running[slot]
            obs_next, _, terminated, truncated, info = envs[slot].step(action)
            steps += 1
            if terminated or truncated:
                results[i] = SequenceEpisode(episode_seed(seed, i), bool(info["success"]), steps,
                                             int(info["stage"]), plan)
                start(slot)
            else:
                running[slot] = (i, obs_next, info, plan, steps)
    return results  # type: ignore[return-value]


def summarize_sequences(episodes: list[SequenceEpisode]) -> dict[str, float | int]:
    """Success, mean steps of all episodes, and on the episodes it solved the policy's mean
    steps over the planner's."""
    solved = [e for e in episodes if e.success]
    ratio = (float(np.mean([e.steps for e in solved]) / np.mean([e.planner_steps for e in solved]))
             if solved else float("nan"))
    return {"success": float(np.mean([e.success for e in episodes])),
            "episodes": len(episodes),
            "mean_steps": float(np.mean([e.steps for e in episodes])),
            "planner_steps": float(np.mean([e.planner_steps for e in episodes])),
            "steps_over_planner": ratio}


def evaluate_sequences(policy_for, sequences, episodes: int, seed: int = 0,
                       num_envs: int = ROOMS, **env_kwargs) -> dict:
    """Each sequence's success, steps and the planner's, as ``evaluate --tasks sequences
    --json`` prints them; ``policy_for(stages)`` gives a ``SequencePolicy``."""
    report = {}
    for sequence in sequences:
        policy = policy_for(as_stages(sequence))
        report[canonical_sequence(policy.stages)] = summarize_sequences(
            run_sequences(policy, episodes, seed, num_envs, **env_kwargs))
    rows = list(report.values())
    solved = [r for r in rows if r["success"] > 0]
    return {"tasks": report,
            "mean_success": float(np.mean([r["success"] for r in rows])) if rows else 0.0,
            "mean_steps_over_planner": float(np.mean([r["steps_over_planner"] for r in solved]))
            if solved else float("nan")}


def act_out_sequence(policy: SequencePolicy, env: PickUpSeqEnv, seed: int,
                     frames: bool = False) -> dict:
    """One episode of ``policy`` in ``env``: as ``compose.act_out``, and the stages done; each
    frame carries the current stage under the room."""
    obs, info = env.reset(seed=seed)
    symbolic = obs.ndim == 3 and obs.shape[0] == env.width
    result = {"mission": info["mission"], "frames": [],
              "planner_steps": fewest_steps(obs, policy.stages) if symbolic else None}
    texts = [describe_sequence((s,), env.room_goals) for s in policy.stages]

    def snap(stage: int) -> None:
        if frames:
            label = (f"stage {stage + 1}/{len(texts)}: {texts[stage]}" if stage < len(texts)
                     else "done")
            result["frames"].append(_with_caption(env.get_frame(highlight=False, tile_size=32),
                                                  label))
    snap(0)
    steps, done = 0, False
    while not done:
        action = int(policy(obs[None], info["goals_present"][None],
                            np.array([info["stage"]]))[0])
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        done = terminated or truncated
        snap(info["stage"])
    return {**result, "steps": steps, "success": bool(info["success"]), "goal": info["goal"],
            "stages_done": info["stage"]}


def _with_caption(frame: np.ndarray, text: str) -> np.ndarray:
    """The frame with a strip of text beneath it."""
    from PIL import Image, ImageDraw

    image = Image.new("RGB", (frame.shape[1], frame.shape[0] + 28), "white")
    image.paste(Image.fromarray(frame), (0, 0))
    ImageDraw.Draw(image).text((4, frame.shape[0] + 8), text[:60], fill="black")
    return np.asarray(image)
