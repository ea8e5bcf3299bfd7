"""Where learned values fail: the composed policy's success on the 18 conjunctions in two sets
of new rooms, acting with the last update's weights or with their Polyak average (the target
network), and how each failed episode ends.

    .venv/bin/goalgebra train-values --run runs/v60k-s1 --seed 1 --max-steps 60000 \
        --target-success 1.01          # no stop: the values at exactly 60k env steps
    .venv/bin/python benchmarks/values_failures.py runs/v60k-s0 runs/v60k-s1 runs/v60k-s2

A failure is a wrong object picked up, or the step limit reached; the last 12 steps of a timed
out episode name the loop it ended in: one state (an action that changes nothing: forward into
a wall, pickup with nothing ahead, toggle, drop, done) or two (left, right, left, ...).
The package's composed policy chooses among the actions that change the room
(``env.noop_actions``); the first columns act on every action, as the policy did before it
(``ComposedPolicy(mask_noops=False)``), and ``--mask-noops`` adds the package's policy.
"""

from __future__ import annotations

import argparse
import collections
import copy
import json

import numpy as np
import torch

from goalgebra.core.algebra import CONJUNCTIONS
from goalgebra.core.env import NO_GOAL
from goalgebra.core.rollout import RoomBatch, episode_seed, evaluate
from goalgebra.values.compose import ComposedPolicy
from goalgebra.values.dqn_run import load_run
from goalgebra.values.qnets import LearnedValues

ACTION_NAMES = ("left", "right", "forward", "pickup", "drop", "toggle", "done")


def acting_with(learners: list, which: str) -> LearnedValues:
    """The learners' values read from their ``net`` or their ``target``."""
    chosen = []
    for learner in learners:
        twin = copy.copy(learner)
        twin.net = getattr(learner, which)
        chosen.append(twin)
    return LearnedValues(chosen)


def failures(values: LearnedValues, episodes: int, seed: int, distractors: int,
             mask_noops: bool = False) -> dict:
    """How the failed episodes end, one room at a time (the same rooms as ``evaluate``)."""
    ends: collections.Counter = collections.Counter()
    rooms = RoomBatch(1, num_distractors=distractors)
    for task in CONJUNCTIONS:
        policy = ComposedPolicy(values, task, mask_noops)
        for i in range(episodes):
            rooms.reset_room(0, episode_seed(seed, i), task)
            states, actions, reached, success = [], [], NO_GOAL, False
            while True:
                action = int(policy(rooms.obs[[0]], rooms.present[[0]])[0])
                states.append((*rooms.agent[0].tolist(), int(rooms.direction[0])))
                actions.append(action)
                _, got, ended, success_now = rooms.step(np.array([0]), np.array([action]))
                reached, success = int(got[0]), bool(success_now[0])
                if ended[0]:
                    break
            if success:
                continue
            if reached != NO_GOAL:
                ends["wrong object"] += 1
                continue
            loop = len(set(states[-12:]))
            if loop == 1:
                ends[f"stuck: {ACTION_NAMES[actions[-1]]}"] += 1
            elif loop == 2 and set(actions[-12:]) == {0, 1}:
                ends["left-right"] += 1
            else:
                ends[f"a loop of {loop} states"] += 1
    return dict(ends.most_common())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="train-values run folders")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="room sets")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--mask-noops", action="store_true",
                        help="also act as the package's policy does: among the actions that "
                             "change the room only")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for run in args.runs:
        saved = load_run(run)
        distractors = saved.config.num_distractors
        row: dict = {"run": run, "env_steps": saved.learners[0].env_steps}
        for which in ("net", "target"):
            values = acting_with(saved.learners, which)
            for seed in args.seeds:
                row[f"{which}, rooms {seed}"] = round(evaluate(
                    lambda t, v=values: ComposedPolicy(v, t, mask_noops=False), CONJUNCTIONS,
                    args.episodes,
                    seed=seed, num_distractors=distractors)["mean_success"], 4)
        net = acting_with(saved.learners, "net")
        row["failures, net, rooms 0"] = failures(net, args.episodes, args.seeds[0], distractors)
        if args.mask_noops:
            for seed in args.seeds:
                ends = failures(net, args.episodes, seed, distractors, mask_noops=True)
                row[f"no-ops masked, net, rooms {seed}"] = round(
                    1 - sum(ends.values()) / (args.episodes * len(CONJUNCTIONS)), 4)
                row[f"failures, no-ops masked, rooms {seed}"] = ends
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
