"""Size on disk of a saved translator of each design on MiniLM, and whether it reads back the
same translations.

    .venv/bin/python benchmarks/translator_checkpoint_size.py
"""

import os
import tempfile

from goalgebra.core.algebra import CONJUNCTIONS, mission_of
from goalgebra.translators.models import (
    build_translator,
    config_for,
    load_translator,
    save_translator,
)


def folder_bytes(folder: str) -> int:
    return sum(os.path.getsize(os.path.join(root, f)) for root, _, files in os.walk(folder)
               for f in files)


def main() -> None:
    missions = [mission_of(t) for t in CONJUNCTIONS]
    for design in ("mix", "phrase"):
        for init in ("pretrained", "random"):
            translator = build_translator(config_for(design, init=init))
            with tempfile.TemporaryDirectory() as folder:
                save_translator(translator, folder, [])
                back, _ = load_translator(folder)
                same = sum(back.translate(m) == translator.translate(m) for m in missions)
                print(f"{design:6s} {init:10s} {folder_bytes(folder) / 1e6:6.2f} MB on disk; "
                      f"{same}/{len(missions)} missions read back the same")


if __name__ == "__main__":
    main()
