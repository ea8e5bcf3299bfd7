"""Pretraining the encoder-decoder on English text, as T5 and BART are pretrained, before it
ever sees a mission.

The paper fine-tunes T5-small, whose encoder, decoder, cross-attention and output head were
trained together on text. The encoder-decoder built here is warm-started from
all-MiniLM-L6-v2, a sentence *encoder*: its cross-attention and the decoder's role start
untrained. ``pretrain`` trains the whole model (MiniLM's word embeddings shared by encoder,
decoder and head, as in T5) on one of two objectives:

- ``span`` (T5's span corruption): ~15% of a sentence's subwords, in spans of mean length 3,
  are each replaced by one sentinel; the target is each sentinel followed by the span it hid.
- ``denoise`` (BART's text infilling): ~30% of the subwords, in spans, each span replaced by
  one mask token; the target is the whole sentence, which trains copying from the input.

The corpus is the docstrings of packages the set-up installs (numpy, scipy, torch,
transformers, ...): English prose no one wrote for this task. Every sentence that holds a word
of the missions (a colour, a type, their synonyms, the verbs "pick", "grab", ...) or an
algebra token is left out (``excluded``), so nothing seen here says what a mission means.

The result is a checkpoint folder (``goalgebra.storage``): the model's weights, AdamW's state,
the step reached and the corpus's checksum, saved every ``checkpoint_every`` steps; a run
resumes from its last version, drawing the same batches (batch ``t`` is seeded by ``t``).

    goalgebra pretrain --objective denoise --out runs/pretrained/denoise
    Seq2SeqConfig(pretraining="runs/pretrained/denoise")   # the translator starts from it
"""

from __future__ import annotations

import ast
import hashlib
import importlib.metadata
import importlib.util
import os
import re
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass

import numpy as np
import torch

from goalgebra import storage
from goalgebra.core.algebra import COLORS, OTHER_WORDINGS, PRIMITIVES, SYNONYMS, TYPES
from goalgebra.options import comparable, from_dict, from_preset, setting, validate
from goalgebra.storage import CheckpointError
from goalgebra.translators.decoding import PRECISIONS, TranslatorError, default_precision

OBJECTIVES = ("span", "denoise")
CORPUS_PACKAGES = ("numpy", "scipy", "torch", "transformers", "matplotlib", "networkx",
                   "sympy", "pydantic", "rich")
"""Where the corpus comes from: the docstrings of these installed packages (permissive open
licences: numpy, scipy, networkx, sympy BSD; torch BSD-3/Apache-2.0; transformers Apache-2.0;
matplotlib its PSF-based licence; pydantic, rich MIT), each one that ``./setup.sh`` installs
without ``--dev``, so that the same versions give the same corpus with or without the test
tools; those not installed are skipped, and the packages read are recorded with their
versions."""

# The words of missions: colours, types and their synonyms, and the verbs of every wording.
MISSION_WORDS = frozenset(COLORS + TYPES + tuple(SYNONYMS.values())
                          + tuple(w.split()[0] for w in OTHER_WORDINGS) + ("pick", "pickup"))
ALGEBRA_TOKENS = frozenset(PRIMITIVES)
SENTINELS = 100  # T5 has 100; MiniLM's vocabulary gives [unused0] ... [unused99]


@dataclass(frozen=True)
class PretrainConfig:
    """How the encoder-decoder is pretrained (``PRESETS``: one per objective)."""

    objective: str = setting("denoise", "span: T5's span corruption; denoise: BART's text "
                                        "infilling (the whole sentence back)",
                             choices=OBJECTIVES)
    steps: int = setting(300, "optimizer steps", minimum=1)
    batch_size: int = setting(32, "sentences a step", minimum=1)
    lr: float = setting(3e-4, "AdamW learning rate", above=0)
    noise: float = setting(0.3, "share of subwords corrupted", above=0)
    mean_span: float = setting(3.0, "mean length of a corrupted span", minimum=1)
    max_subwords: int = setting(48, "sentences cut to this many subwords", minimum=4)
    sentences: int = setting(50000, "corpus sentences at most", minimum=1)
    packages: list[str] = setting(help="installed packages whose docstrings are the corpus",
                                  factory=lambda: list(CORPUS_PACKAGES))
    checkpoint_every: int = setting(100, "steps between saved versions", minimum=1)
    # the machine's faster one (RESULTS); checkpoints made before this setting ran fp32
    precision: str = setting(default_precision(), "a step's matrix products: bf16 (autocast; "
                             "weights and updates stay fp32) or fp32; the default is this "
                             "CPU's faster one", choices=PRECISIONS)
    seed: int = setting(0, "random seed", minimum=0)

    def __post_init__(self):
        validate(self)
        if self.noise >= 1:
            raise ValueError("setting 'noise' must be below 1")


PRESETS: dict[str, PretrainConfig] = {
    # the default: after 300 steps it reads 8 of 18 missions before any fine-tuning, where span
    # corruption after 400 reads none (benchmarks/RESULTS.md)
    "denoise": PretrainConfig(),  # BART's 30%
    "span": PretrainConfig(objective="span", noise=0.15, steps=400),  # T5's 15%, spans of 3
}


def make_config(preset: str = "denoise", **fields) -> PretrainConfig:
    return from_preset(PRESETS, preset, **fields)


# --- the corpus -------------------------------------------------------------------------------

_PROSE = re.compile(r"[A-Z][A-Za-z ,;:'()-]*[a-z]\.")  # a sentence of words alone: no code
_SENTENCE_END = re.compile(r"(?<=[a-z]\.)\s+(?=[A-Z])")


def excluded(sentence: str) -> bool:
    """Whether a sentence names anything a mission does: a mission word (also in a plural or
    verb form: "balls", "picked", "keys") or an algebra token."""
    if any(token in sentence for token in ALGEBRA_TOKENS):
        return True
    for word in re.findall(r"[a-z]+", sentence.lower()):
        forms = {word, word.removesuffix("s"), word.removesuffix("es"),
                 word.removesuffix("ed"), word.removesuffix("ing")}
        if forms & MISSION_WORDS:
            return True
    return False


def sentences_of(text: str) -> Iterator[str]:
    """The prose sentences of a docstring: its paragraphs up to the first section heading or
    example, split into sentences of 6-40 plain words."""
    for paragraph in re.split(r"\n\s*\n", text):
        lines = [line.strip() for line in paragraph.splitlines()]
        if any(set(line) <= set("-=~^") and line for line in lines) or \
                any(line.startswith((">>>", "..", ":", "Args", "Parameters")) for line in lines):
            break  # numpydoc / Google sections, doctests, directives: no more prose
        for sentence in _SENTENCE_END.split(" ".join(lines)):
            if _PROSE.fullmatch(sentence) and 6 <= len(sentence.split()) <= 40:
                yield sentence


def package_files(package: str) -> list[str]:
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        return []
    files = []
    for root in spec.submodule_search_locations:
        for folder, dirs, names in os.walk(root):
            dirs[:] = sorted(d for d in dirs if d not in ("tests", "testing", "__pycache__"))
            files += [os.path.join(folder, n) for n in sorted(names) if n.endswith(".py")]
    return files


HOLDS_STATEMENTS = (ast.stmt, ast.excepthandler, ast.match_case)


def docstrings(path: str) -> Iterator[str]:
    try:
        with open(path, encoding="utf-8") as f:
            tree = ast.parse(f.read())
    except (SyntaxError, UnicodeDecodeError, ValueError, OSError):
        return
    # ast.walk's breadth-first order over the statements alone: a docstring's owner is a
    # statement (or the module), and statements hold statements only in their lists, so the
    # expressions (most of the tree, ~60% of the time ast.walk took) are never visited
    queue = deque([tree])
    while queue:
        node = queue.popleft()
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            text = ast.get_docstring(node)
            if text:
                yield text
        for _, value in ast.iter_fields(node):
            if isinstance(value, list):
                queue.extend(v for v in value if isinstance(v, HOLDS_STATEMENTS))


def build_corpus(limit: int, packages: tuple[str, ...] = CORPUS_PACKAGES
                 ) -> tuple[list[str], dict]:
    """Up to ``limit`` distinct sentences, in a fixed order (packages as listed, files sorted),
    none ``excluded``; and a record of where they came from (packages and versions, the
    sentences left out, a checksum of the text)."""
    seen: dict[str, None] = {}
    read, dropped = {}, 0
    for package in packages:
        files = package_files(package)
        if not files:
            continue
        read[package] = _version(package)
        for path in files:
            for text in docstrings(path):
                for sentence in sentences_of(text):
                    if excluded(sentence):
                        dropped += 1
                    else:
                        seen.setdefault(sentence)
                    if len(seen) >= limit:
                        break
        if len(seen) >= limit:
            break
    corpus = list(seen)[:limit]
    if not corpus:
        raise TranslatorError("no corpus: none of the packages "
                              f"{', '.join(packages)} is installed with docstrings")
    digest = hashlib.sha256("\n".join(corpus).encode()).hexdigest()
    return corpus, {"packages": read, "sentences": len(corpus), "excluded_sentences": dropped,
                    "words": sum(len(s.split()) for s in corpus), "sha256": digest}


def _version(package: str) -> str:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


# --- the objectives ---------------------------------------------------------------------------


def corrupted_spans(n: int, noise: float, mean_span: float, rng: np.random.Generator
                    ) -> list[tuple[int, int]]:
    """T5's noise mask of ``n`` positions as (start, end) spans: ``round(n * noise)`` noise
    positions (at least 1, at most n - 1) in ``round(noise positions / mean_span)`` spans,
    span and gap lengths drawn as random partitions. Unlike T5, whose inputs are 512 subwords
    long, a sentence may end in plain text: else a lone span would always be its tail."""
    noisy = min(max(1, round(n * noise)), n - 1)
    spans = max(1, min(round(noisy / mean_span), noisy, n - noisy))

    def partition(total: int, parts: int) -> list[int]:  # ``parts`` positive lengths
        cuts = np.sort(rng.choice(np.arange(1, total), parts - 1, replace=False)) \
            if parts > 1 else np.array([], dtype=int)
        return np.diff(np.concatenate([[0], cuts, [total]])).tolist()

    noise_lengths = partition(noisy, spans)
    gaps = partition(n - noisy + 1, spans + 1)  # the first >= 1 (never hide the first
    out, at = [], 0  # subword), the last >= 0 once the 1 borrowed is returned
    for gap, length in zip(gaps, noise_lengths, strict=False):
        at += gap
        out.append((at, at + length))
        at += length
    return out


def example(ids: list[int], config: PretrainConfig, special: dict,
            rng: np.random.Generator) -> tuple[list[int], list[int]]:
    """(encoder input, decoder target) of one sentence's subwords (no special tokens)."""
    spans = corrupted_spans(len(ids), config.noise, config.mean_span, rng)
    source, target, at = [special["cls"]], [], 0
    for k, (start, end) in enumerate(spans):
        source += ids[at:start]
        if config.objective == "span":
            source.append(special["sentinels"][k])
            target += [special["sentinels"][k]] + ids[start:end]
        else:
            source.append(special["mask"])
        at = end
    source += ids[at:] + [special["sep"]]
    if config.objective == "denoise":
        target = list(ids)
    return source, target + [special["sep"]]


def special_ids(tokenizer) -> dict:
    """The ids of the tokenizer's special tokens, and of its ``[unused0]`` ... ``[unused99]``
    as T5's sentinels."""
    sentinels = tokenizer.convert_tokens_to_ids([f"[unused{k}]" for k in range(SENTINELS)])
    if tokenizer.unk_token_id in sentinels:
        raise TranslatorError("the tokenizer has no [unused0] ... [unused99] for sentinels")
    return {"cls": tokenizer.cls_token_id, "sep": tokenizer.sep_token_id,
            "mask": tokenizer.mask_token_id, "pad": tokenizer.pad_token_id,
            "sentinels": sentinels}


def batch(encoded: list[list[int]], step: int, config: PretrainConfig, special: dict
          ) -> dict[str, torch.Tensor]:
    """Step ``step``'s batch: sentences and corruption drawn from a generator seeded by the
    step, so a resumed run draws what the uninterrupted one would have."""
    rng = np.random.default_rng([config.seed, step])
    pairs = [example(encoded[i], config, special, rng)
             for i in rng.integers(len(encoded), size=config.batch_size)]
    pad = special["pad"]

    def padded(rows: list[list[int]], value: int) -> torch.Tensor:
        width = max(len(r) for r in rows)
        return torch.tensor([r + [value] * (width - len(r)) for r in rows])

    source = padded([s for s, _ in pairs], pad)
    labels = padded([t for _, t in pairs], -100)
    # teacher forcing: the decoder reads the start token, then the target shifted right
    shifted = torch.cat([torch.full((len(pairs), 1), special["cls"]), labels[:, :-1]], 1)
    return {"input_ids": source, "attention_mask": (source != pad).long(),
            "decoder_input_ids": shifted.masked_fill(shifted == -100, pad),
            "decoder_attention_mask": (shifted != -100).long(), "labels": labels}


def loss_of(model, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
    """Mean cross-entropy of the target subwords (teacher forcing)."""
    logits = model(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"],
                   decoder_input_ids=inputs["decoder_input_ids"],
                   decoder_attention_mask=inputs["decoder_attention_mask"]).logits
    return torch.nn.functional.cross_entropy(logits.flatten(0, 1).float(),
                                             inputs["labels"].flatten(), ignore_index=-100)


# --- the run ----------------------------------------------------------------------------------

META = "pretrain.json"


def pretrain(config: PretrainConfig, out: str, model, tokenizer,
             corpus: tuple[list[str], dict] | None = None,
             log: Callable[[str], None] = print) -> dict:
    """Pretrain ``model`` (the MiniLM encoder-decoder, ``models.minilm_encoder_decoder``; a
    tiny one in tests) on ``config.objective`` for ``config.steps`` steps, resuming from
    ``out``'s last version; returns ``out``'s metadata. A folder made with another config or
    corpus is refused, never mixed."""
    sentences, source = corpus or build_corpus(config.sentences, tuple(config.packages))
    special = special_ids(tokenizer)
    encoded = [ids[:config.max_subwords] for ids in
               tokenizer(sentences, add_special_tokens=False)["input_ids"] if len(ids) >= 4]
    try:  # the fused kernel (torch >= 2.4 on a CPU) is several times faster
        optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, fused=True)
    except (RuntimeError, ValueError):
        optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr)
    meta = {"config": asdict(config), "corpus": source, "step": 0, "losses": [],
            "seconds": 0.0, "provenance": storage.provenance()}
    if storage.has_version(out):
        meta = resume(out, config, source, model, optimizer)
        log(f"resuming {out} at step {meta['step']:,}")
        asked, meta["config"] = meta["config"]["steps"], asdict(config)  # steps may change
        if meta["step"] >= config.steps and asked != config.steps:
            save(out, model, optimizer, meta)  # a run cut short: finished at this length
    model.train()  # dropout on, as in T5's and BART's pretraining
    started, window = time.perf_counter(), []
    for step in range(meta["step"], config.steps):
        torch.manual_seed(config.seed * 1_000_003 + step)  # dropout's masks: resumable too
        with torch.autocast(next(model.parameters()).device.type, dtype=torch.bfloat16,
                            enabled=config.precision == "bf16"):
            loss = loss_of(model, batch(encoded, step, config, special))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        window.append(loss.item())
        if (step + 1) % config.checkpoint_every == 0 or step + 1 == config.steps:
            meta["seconds"] += time.perf_counter() - started
            started = time.perf_counter()
            meta["losses"].append({"step": step + 1, "loss": float(np.mean(window))})
            meta["step"] = step + 1
            save(out, model, optimizer, meta)
            log(f"pretrain {config.objective}: step {step + 1:,}/{config.steps:,}, loss "
                f"{np.mean(window):.3f}, {meta['seconds']:.0f} s")
            window = []
    model.eval()
    return meta


def save(out: str, model, optimizer, meta: dict) -> None:
    from safetensors.torch import save_file, save_model

    with storage.new_version(out, {"kind": "pretrained", "step": meta["step"]}) as tmp:
        save_model(model, os.path.join(tmp, "model.safetensors"))
        save_file(storage.optimizer_tensors(optimizer, "adamw"),
                  os.path.join(tmp, "optimizer.safetensors"))
        model.config.save_pretrained(tmp)
        storage.write_json(os.path.join(tmp, META), meta)


def read(out: str) -> tuple[str, dict]:
    """(path of the newest version, its metadata), every file checked against its checksum;
    TranslatorError in one line when the folder is missing, incomplete or modified."""
    try:
        version = storage.read_version(out, "pretrained model")
        if version[1]["meta"].get("kind") != "pretrained":
            raise CheckpointError(f"{out} holds no pretrained model (goalgebra pretrain)")
        for name in version[1]["files"]:
            storage.verified(version, name)
        meta = storage.read_json(os.path.join(version[0], META))
        from_dict(PretrainConfig, meta["config"], "its config")
    except CheckpointError as error:
        raise TranslatorError(str(error)) from None
    except (ValueError, KeyError, TypeError) as error:
        raise TranslatorError(f"{out}/{META} is corrupt: {storage.first_line(error)}") from None
    return version[0], meta


def load_weights(model, out: str) -> dict:
    """Load a pretrained checkpoint's weights into ``model`` (checked); its metadata."""
    from safetensors.torch import load_model

    path, meta = read(out)
    try:
        missing, unexpected = load_model(model, os.path.join(path, "model.safetensors"))
    except Exception as error:  # safetensors and torch raise several kinds for a bad file
        raise TranslatorError(f"{path}/model.safetensors does not fit this model: "
                              f"{storage.first_line(error)}") from None
    if not all(torch.isfinite(p).all() for p in model.parameters()):
        raise TranslatorError(f"{path}/model.safetensors holds non-finite weights")
    return meta


def resume(out: str, config: PretrainConfig, source: dict, model, optimizer) -> dict:
    from safetensors.torch import load_file

    path, meta = read(out)
    mine = comparable({**asdict(config), "steps": None, "checkpoint_every": None})
    theirs = comparable({**meta["config"], "steps": None, "checkpoint_every": None})
    if mine != theirs or meta["corpus"]["sha256"] != source["sha256"]:
        raise TranslatorError(f"{out} was pretrained with another config or corpus; choose "
                              "another --out")
    load_weights(model, out)
    storage.load_optimizer(optimizer, load_file(os.path.join(path, "optimizer.safetensors")),
                           "adamw")
    return meta
