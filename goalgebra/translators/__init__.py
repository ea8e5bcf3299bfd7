"""Translators from missions to expressions: decoding over the algebra's tokens
(``decoding``), the three designs (``seq2seq``, ``pointer``, ``phrase``), building, saving and
loading any of them (``models``), and RL fine-tuning (``finetune``) on logic or environment
rewards (``feedback``)."""

import os

DEFAULT_TRANSLATOR = os.path.join("runs", "translator")  # what `follow` reads, `reproduce` leaves
