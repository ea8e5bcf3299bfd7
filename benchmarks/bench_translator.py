"""Translator: does a first task get solved within 100 steps, and what does a step cost.

    .venv/bin/python benchmarks/bench_translator.py --seeds 10

For each setting and seed: a fresh pretrained MiniLM encoder-decoder is fine-tuned on
"pick up the red ball" (exact value functions, 1 distractor) for at most 100 steps, checked
every 10 steps. Then timings (medians): one training step at 8 samples with logic feedback,
one greedy translation, one 50-rollout env reward on exact values.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from goalgebra.core.algebra import truth_of
from goalgebra.core.rollout import RoomBatch
from goalgebra.experiments.serial import PRESETS
from goalgebra.translators.decoding import FROZEN
from goalgebra.translators.feedback import env_reward
from goalgebra.translators.finetune import (
    CHECK_EPISODES,
    FinetuneConfig,
    finetune,
    make_optimizer,
    train_step,
)
from goalgebra.translators.models import build_translator
from goalgebra.translators.seq2seq import Seq2SeqConfig
from goalgebra.values.exact import ExactValues

MISSION = "pick up the red ball"
SETTINGS = [  # (feedback, update, solved_by)
    ("logic", "default", "equivalence"),
    ("env", "default", "equivalence"),
    ("logic", "default", "rollouts"),
    ("env", "default", "rollouts"),
    ("logic", "paper", "equivalence"),
]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--settings", nargs="*", default=None,
                        help="feedback/update/solved_by keys to run (default: all)")
    parser.add_argument("--no-timing", action="store_true")
    parser.add_argument("--frozen", default="default", choices=["default", *FROZEN])
    parser.add_argument("--repeats", action="store_true",
                        help="let an operand repeat (x and x), as before 2026-12-13")
    # the encoder-decoder's settings (the paper preset's; the pointer's are FinetuneConfig's)
    parser.add_argument("--lr", type=float, default=PRESETS["paper"].finetune.lr)
    parser.add_argument("--entropy-bonus", type=float,
                        default=PRESETS["paper"].finetune.entropy_bonus)
    parser.add_argument("--out", default="runs/translator-bench.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    values, truth = ExactValues(), truth_of(MISSION)
    results = {}
    for feedback, update, solved_by in SETTINGS:
        key = f"{feedback}/{update}/{solved_by}"
        if args.settings is not None and key not in args.settings:
            continue
        runs = []
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            torch.manual_seed(seed)
            tr = build_translator(Seq2SeqConfig(well_formed=update == "default",
                                                distinct=not args.repeats))
            config = FinetuneConfig(feedback=feedback, update=update, seed=seed, max_steps=100,
                                    check_every=10, solved_by=solved_by, frozen=args.frozen,
                                    lr=args.lr, entropy_bonus=args.entropy_bonus,
                                    check_episodes=CHECK_EPISODES, on_equal="skip")
            out = finetune(tr, make_optimizer(tr, config), MISSION, truth, values, config,
                           log=lambda _: None)
            runs.append({"seed": seed, "solved": out["solved"], "steps": out["steps"],
                         "greedy": out["checks"][-1]["greedy"]})
        results[key] = runs
        solved = [r for r in runs if r["solved"]]
        print(f"| {key} | {len(solved)}/{len(runs)} | "
              f"{statistics.median([r['steps'] for r in runs]):.0f} |", flush=True)

    if args.no_timing:
        _write(args.out, results)
        return
    torch.manual_seed(0)
    tr = build_translator(Seq2SeqConfig(distinct=True))
    config = FinetuneConfig(feedback="logic", frozen=args.frozen, lr=args.lr,
                            entropy_bonus=args.entropy_bonus, on_equal="skip")
    optimizer = make_optimizer(tr, config)
    rng, gen = np.random.default_rng(0), torch.Generator().manual_seed(0)
    reward_rooms = RoomBatch(50)
    step_times, update_times = [], []
    for _ in range(30):  # one training step: sample 8, logic rewards, update
        t = time.perf_counter()
        updated = train_step(tr, optimizer, MISSION, truth, values, config, rng, gen,
                             reward_rooms)
        (update_times if updated else step_times).append(time.perf_counter() - t)
    translate_times = []
    for _ in range(20):
        t = time.perf_counter()
        tr.translate(MISSION)
        translate_times.append(time.perf_counter() - t)
    rooms = RoomBatch(50)
    reward_times = {}
    for text in ("pickup_red and pickup_ball", "pickup_blue and pickup_key"):
        times = []
        for seed in range(10):
            t = time.perf_counter()
            env_reward(text, truth, values, rooms, 50, seed=seed)
            times.append(time.perf_counter() - t)
        reward_times[text] = statistics.median(times)
    timing = {"train_step_with_update_s": statistics.median(update_times),
              "train_step_skipped_s": statistics.median(step_times) if step_times else None,
              "steps_with_update": len(update_times),
              "greedy_translation_s": statistics.median(translate_times),
              "env_reward_50_rollouts_s": reward_times, "threads": args.threads}
    results["timing"] = timing
    print(json.dumps(timing, indent=2))
    _write(args.out, results)


def _write(path: str, results: dict) -> None:
    with open(path, "w") as f:
        json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
