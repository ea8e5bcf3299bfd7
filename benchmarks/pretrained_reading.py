"""What an encoder-decoder reads before any fine-tuning: the greedy expression of each of the 18
missions, for MiniLM alone and for each `goalgebra pretrain` checkpoint, constrained to
well-formed expressions and free. A model that gives one output for every mission has nothing
to transfer; one that copies mission words into algebra tokens reads some missions already.

    .venv/bin/python benchmarks/pretrained_reading.py runs/pretrained/span runs/pretrained/denoise

Prints a Markdown table: right readings of 18, distinct readings, the commonest reading.
"""

from __future__ import annotations

import argparse
import collections
import os

import torch

from goalgebra.core.algebra import CONJUNCTIONS, AlgebraError, equivalent, mission_of, parse
from goalgebra.translators.models import build_translator
from goalgebra.translators.seq2seq import Seq2SeqConfig


def reading(config: Seq2SeqConfig) -> tuple[int, int, str]:
    """(right of 18, distinct readings, the commonest reading and its count)."""
    torch.manual_seed(0)  # MiniLM leaves the cross-attention random: the same draw each time
    translator = build_translator(config)
    texts = [translator.translate(mission_of(t))[0] for t in CONJUNCTIONS]

    def right(text: str, truth: str) -> bool:
        try:
            return equivalent(parse(text), truth)
        except AlgebraError:
            return False
    common, count = collections.Counter(texts).most_common(1)[0]
    return sum(map(right, texts, CONJUNCTIONS)), len(set(texts)), f"'{common}' ×{count}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pretrained", nargs="*", help="goalgebra pretrain folders")
    args = parser.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    print("| model | decoding | right of 18 | distinct readings | commonest |")
    print("|---|---|---:|---:|---|")
    for folder in [""] + args.pretrained:
        name = os.path.basename(os.path.normpath(folder)) if folder else "MiniLM alone"
        for well_formed in (True, False):
            right, distinct, common = reading(Seq2SeqConfig(pretraining=folder,
                                                            well_formed=well_formed))
            print(f"| {name} | {'well-formed' if well_formed else 'free'} | {right} | "
                  f"{distinct} | {common} |")


if __name__ == "__main__":
    main()
