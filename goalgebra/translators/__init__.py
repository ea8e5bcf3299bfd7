"""Translators from missions to expressions: what any of them refuses (``missions``), decoding
over the algebra's tokens (``decoding``), the three designs (``seq2seq``, ``pointer``,
``phrase``; the phrase design's grammar and a saved one read without torch: ``reading``),
building, saving and loading any of them (``models``), and RL fine-tuning (``finetune``) on
logic or environment rewards (``feedback``)."""

import os

DEFAULT_TRANSLATOR = os.path.join("runs", "translator")  # what `follow` reads, `reproduce` leaves
