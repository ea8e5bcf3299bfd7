"""Probe: the pointer translator (``mix``, repeat prior 0) in series with its scalar repeat
penalty on its own learning rate (a scalar on the weights' Adam step barely moves in the few
steps a task takes).

    .venv/bin/python benchmarks/probe_pointer_lr.py --query-gain 5 --repeat-lr-mult 100 \
        --out benchmarks/results/probe_pointer_repeat_lr100.json

Same protocol as ``goalgebra serial --design mix --repeat-prior 0`` (lr 3e-3, entropy bonus
0.05, 5 trials, logic feedback, exact values), one thread.
"""

from __future__ import annotations

import argparse
import json

import torch

import goalgebra.experiments as experiments
from goalgebra.exact import ExactValues


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--query-gain", type=float, default=5.0)
    parser.add_argument("--repeat-lr-mult", type=float, default=100.0)
    parser.add_argument("--init", default="pretrained", choices=["pretrained", "random"])
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    torch.set_num_threads(1)

    def make_optimizer(translator, config):
        penalty = translator.model.repeat_penalty
        rest = [p for p in translator.trainable(translator.default_frozen) if p is not penalty]
        return torch.optim.AdamW([{"params": rest},
                                  {"params": [penalty], "lr": config.lr * args.repeat_lr_mult,
                                   "weight_decay": 0.0}], lr=config.lr, fused=True)

    experiments.make_optimizer = make_optimizer  # the one change from `goalgebra serial`
    config = experiments.SerialConfig(design="mix", repeat_prior=0.0, trials=args.trials,
                                      query_gain=args.query_gain, init=args.init)
    config.finetune.lr, config.finetune.entropy_bonus = 3e-3, 0.05
    records = []
    for i in range(args.trials):
        records.append(experiments.trial(config, i, ExactValues(), log=lambda _: None))
        print(f"trial {i}: steps {records[-1]['steps']}", flush=True)
    summary = experiments.summarize(records)
    print(json.dumps({k: summary[k] for k in ("mean_steps_per_task", "task2_reduction",
                                              "last_reduction", "solved_at_zero_after_third",
                                              "zero_shot_dips_per_trial", "unsolved")}))
    with open(args.out, "w") as f:
        json.dump({"args": vars(args), "summary": summary, "trials": records}, f)


if __name__ == "__main__":
    main()
