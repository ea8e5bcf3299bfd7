"""Learned value functions (default preset): budget, wall time and success against the exact
policy on the same rooms.

    .venv/bin/python benchmarks/bench_values.py --distractors 1 --seeds 0 1 2 --out runs/bench

For each seed it trains ``goalgebra train-values`` in RUN/d{N}-s{seed} (or reuses a finished
run there), then evaluates the learned and the exact composed policies on the 18 conjunctions,
the 9 primitives and the extended tasks (200 episodes each, the same seeded rooms for both),
and writes one JSON per seed beside the run plus a Markdown summary to stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from goalgebra import storage
from goalgebra.core.algebra import CONJUNCTIONS, EXTENDED, PRIMITIVES
from goalgebra.core.rollout import evaluate
from goalgebra.values.compose import ComposedPolicy
from goalgebra.values.dqn import make_config
from goalgebra.values.dqn_run import load_run, train
from goalgebra.values.exact import ExactValues
from goalgebra.values.qnets import LearnedValues


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--distractors", type=int, default=1)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--max-steps", type=int, default=300_000)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--rbar-min", type=float, default=-0.1)
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=JSON",
                        help="DQNConfig fields other than the default's, e.g. action_gap=0.5 "
                             "mask_noops=true (the run folder is named for them)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--out", default="runs/bench")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    try:
        fields = {k: json.loads(v) for k, v in (field.split("=", 1) for field in args.set)}
        make_config(**fields)  # an unknown field or a bad value: refused before any training
    except (ValueError, TypeError) as error:  # no "=", not JSON, not a DQNConfig setting
        parser.error(f"--set takes DQNConfig FIELD=JSON pairs ({' '.join(args.set)!r}): "
                     f"{str(error).splitlines()[0]}")
    rows = []
    for seed in args.seeds:
        tag = ("" if args.rbar_min == -0.1 else f"-rbar{args.rbar_min:g}") + \
            "".join(f"-{field}" for field in args.set)
        run = os.path.join(args.out, f"d{args.distractors}{tag}-s{seed}")
        start = time.perf_counter()
        if not storage.has_version(run):
            train(make_config(num_distractors=args.distractors, seed=seed,
                              max_steps=args.max_steps, rbar_min=args.rbar_min, **fields), run,
                  progress=False)
        wall = time.perf_counter() - start
        saved = load_run(run)
        learners, state = saved.learners, saved.meta
        learned = LearnedValues(learners)
        exact = ExactValues()
        result = {"seed": seed, "distractors": args.distractors, "rbar_min": args.rbar_min,
                  "set": fields,
                  "wall_s": state["wall_s"],
                  "env_steps": learners[0].env_steps, "updates": learners[0].updates,
                  "solved": learners[0].finished}
        for name, tasks in [("conjunctions", CONJUNCTIONS), ("primitives", PRIMITIVES),
                            ("extended", EXTENDED)]:
            for policy, values in [("learned", learned), ("exact", exact)]:
                result[f"{name}_{policy}"] = evaluate(
                    lambda t, v=values: ComposedPolicy(v, t), tasks, args.episodes, seed=0,
                    num_distractors=args.distractors)
        with open(os.path.join(run, "bench.json"), "w") as f:
            json.dump(result, f, indent=2)
        rows.append(result)
        print(f"seed {seed}: trained in {wall:.0f} s this call ({state['wall_s']:.0f} s in all)",
              flush=True)

    def mean(key, field="mean_success"):
        return np.mean([r[key][field] for r in rows])

    def steps(key):
        return np.mean([np.mean([t["mean_steps"] for t in r[key]["tasks"].values()]) for r in rows])

    print(f"\n| {args.distractors} distractor(s), seeds {args.seeds} | learned | exact |")
    print("|---|---:|---:|")
    print(f"| env steps (mean) | {np.mean([r['env_steps'] for r in rows]):,.0f} | |")
    print(f"| updates (mean) | {np.mean([r['updates'] for r in rows]):,.0f} | |")
    print(f"| training wall s (mean, max) | {np.mean([r['wall_s'] for r in rows]):.0f}, "
          f"{max(r['wall_s'] for r in rows):.0f} | |")
    for name in ("conjunctions", "primitives", "extended"):
        print(f"| {name}: mean success | {mean(f'{name}_learned'):.3f} | "
              f"{mean(f'{name}_exact'):.3f} |")
    worst = min(min(t["success"] for t in r["primitives_learned"]["tasks"].values()) for r in rows)
    print(f"| primitives: worst success | {worst:.3f} | 1.000 |")
    print(f"| conjunctions: mean episode length | {steps('conjunctions_learned'):.2f} | "
          f"{steps('conjunctions_exact'):.2f} |")


if __name__ == "__main__":
    main()
