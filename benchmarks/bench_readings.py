"""Greedy readings of a series: the 86 missions of ``algebra.reading_sets`` (BabyAI's 18, other
wordings, synonyms), read after every task of ``serial`` and the control, one mission at a time
(``sample(greedy=True)``, the path before 2026-12-22) and together (``read_greedy``).

    .venv/bin/python benchmarks/bench_readings.py [--repeats 5] [--threads 1]

The encoder-decoder (MiniLM warm start, the control's architecture) in both grammars; medians
of ``--repeats`` runs each, side by side, and whether both paths read alike.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from goalgebra.core.algebra import reading_sets
from goalgebra.translators.models import build_translator
from goalgebra.translators.seq2seq import Seq2SeqConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--limit", type=int, help="only the first LIMIT missions (a smoke test)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    missions = [m for ms, _ in reading_sets().values() for m in ms][:args.limit]
    rows = []
    for grammar in ("conjunctive", "extended"):
        torch.manual_seed(0)
        tr = build_translator(Seq2SeqConfig(grammar=grammar))
        alone, together = [], []
        with torch.no_grad():
            for _ in range(args.repeats):
                start = time.perf_counter()
                one = [tr.sample(m, greedy=True)[0] for m in missions]
                alone.append(time.perf_counter() - start)
                start = time.perf_counter()
                batch = tr.read_greedy(missions)
                together.append(time.perf_counter() - start)
        a, b = statistics.median(alone), statistics.median(together)
        rows.append({"grammar": grammar, "missions": len(missions), "one_at_a_time_s": round(a, 3),
                     "together_s": round(b, 3), "speedup": round(a / b, 2),
                     "same_readings": one == batch})
        print(json.dumps(rows[-1]))


if __name__ == "__main__":
    main()
