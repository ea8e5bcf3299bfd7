"""Pretraining (T5's span corruption, BART's text infilling): the corruption, the corpus's
exclusion of mission words, learning on a toy corpus, checksummed checkpoints, resuming."""

import os
import re

import numpy as np
import pytest
import torch

from goalgebra.translators.missions import TranslatorError
from goalgebra.translators.pretrain import (
    batch,
    build_corpus,
    corrupted_spans,
    docstrings,
    example,
    excluded,
    load_weights,
    loss_of,
    make_config,
    pretrain,
    read,
    special_ids,
)
from tests.conftest import tiny_bert

# Written out by hand, not taken from the module: the words a mission may hold.
MISSION_WORD = re.compile(
    r"\b(red|blue|green|gr[ae]y|purple|violet|yellow|box(es|ed)?|balls?|keys?|spheres?|"
    r"containers?|pick(s|ed|ing)?|pickup|grab\w*|fetch\w*|bring\w*)\b|pickup_", re.IGNORECASE)

TOY = ["Every river runs down to the sea in the end.",
       "The old mill turns slowly when the wind blows hard.",
       "Small birds sing early on quiet summer mornings.",
       "A long road winds over the hills toward the town."]


@pytest.mark.parametrize("seed", range(20))
def test_corrupted_spans_hide_about_the_asked_share_in_disjoint_spans(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 60))
    spans = corrupted_spans(n, 0.15, 3.0, rng)
    hidden = sum(e - s for s, e in spans)
    assert hidden == min(max(1, round(n * 0.15)), n - 1)
    assert spans[0][0] >= 1 and spans[-1][1] <= n
    assert all(a[1] < b[0] for a, b in zip(spans, spans[1:], strict=False))  # gaps between


def test_a_lone_span_falls_anywhere_but_the_first_subword():
    """One span in ten subwords: its start takes every position 1..8 (2 hidden), not only the
    tail (T5's partition ends on noise, which on one sentence would always hide its end)."""
    rng = np.random.default_rng(0)
    starts = {corrupted_spans(10, 0.2, 3.0, rng)[0][0] for _ in range(400)}
    assert starts == set(range(1, 9))


def test_span_corruption_and_infilling_examples_by_hand(tokenizer):
    special = special_ids(tokenizer)
    ids = list(range(2000, 2010))  # ten subwords
    rng = np.random.default_rng(3)
    spans = corrupted_spans(10, 0.3, 3.0, np.random.default_rng(3))
    source, target = example(ids, make_config("span", noise=0.3), special, rng)
    # the target is each sentinel and the span it hid; the source keeps everything else
    expected_source, expected_target, at = [special["cls"]], [], 0
    for k, (s, e) in enumerate(spans):
        expected_source += ids[at:s] + [special["sentinels"][k]]
        expected_target += [special["sentinels"][k]] + ids[s:e]
        at = e
    assert source == expected_source + ids[at:] + [special["sep"]]
    assert target == expected_target + [special["sep"]]
    source, target = example(ids, make_config("denoise"), special, np.random.default_rng(3))
    assert target == ids + [special["sep"]]  # BART: the whole sentence back
    assert special["mask"] in source and special["sentinels"][0] not in source


def test_the_corpus_holds_no_mission_word_or_algebra_token():
    corpus, source = build_corpus(3000, ("numpy",))
    assert source["sentences"] == len(corpus) > 500 and source["excluded_sentences"] > 0
    assert not [s for s in corpus if MISSION_WORD.search(s)]
    assert len(set(corpus)) == len(corpus)


@pytest.mark.parametrize(("sentence", "out"), [
    ("Return the keys of the mapping.", True), ("Values picked at random.", True),
    ("The grey area of the plot.", True), ("Use pickup_red here.", True),
    ("Reduce the array along an axis.", False), ("Fetched rows are kept.", True),
    ("Boxed values are returned.", True),
    ("Credit the author.", False)])
def test_excluded_by_hand(sentence, out):
    assert excluded(sentence) == out
    assert bool(MISSION_WORD.search(sentence)) == out


def test_building_the_corpus_twice_gives_the_same_text():
    assert build_corpus(200, ("numpy",))[1]["sha256"] == build_corpus(200, ("numpy",))[1]["sha256"]


NESTED = '''"""Module."""
import os
if os.sep:
    def a():
        """In an if."""
        def inner():
            "Nested, single quotes."
try:
    class B:
        """In a try."""
        async def c(self):
            """Async."""
except ImportError:
    def d():
        """In a handler."""
else:
    pass
finally:
    def e():
        """In finally."""
match os.name:
    case "posix":
        def f():
            """In a case."""
    case _:
        pass
with open(os.devnull) as handle:
    def g():
        """In a with."""
x = lambda: "not a docstring"
def h():
    y = 1
    """After a statement: not a docstring."""
'''


def test_docstrings_come_in_ast_walks_order_from_every_statement_list(tmp_path):
    """The oracle walks every node (ast.walk); the module visits statements only."""
    import ast

    path = tmp_path / "nested.py"
    path.write_text(NESTED)
    kinds = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)
    expected = [ast.get_docstring(node) for node in ast.walk(ast.parse(NESTED))
                if isinstance(node, kinds) and ast.get_docstring(node)]
    assert len(expected) == 9 and list(docstrings(str(path))) == expected


def test_a_corpus_from_no_installed_package_is_refused():
    with pytest.raises(TranslatorError, match="no corpus"):
        build_corpus(10, ("no_such_package_here",))


def toy_config(objective: str, **fields):
    return make_config(objective, **{"batch_size": 8, "lr": 3e-3, "checkpoint_every": 50, **fields})


def greedy(model, source: list[int], start: int, end: int, steps: int = 12) -> list[int]:
    out = [start]
    with torch.no_grad():
        for _ in range(steps):
            logits = model(input_ids=torch.tensor([source]),
                           decoder_input_ids=torch.tensor([out])).logits
            out.append(int(logits[0, -1].argmax()))
            if out[-1] == end:
                break
    return out[1:]


def toy_model(tokenizer):
    """A small encoder-decoder (64 wide, 2 layers, no dropout) that can learn the toy."""
    from transformers import BertConfig, EncoderDecoderConfig, EncoderDecoderModel

    from goalgebra.translators.models import share_embeddings

    kw = dict(vocab_size=tokenizer.vocab_size, hidden_size=64, num_hidden_layers=2,
              num_attention_heads=4, intermediate_size=128, hidden_dropout_prob=0.0,
              attention_probs_dropout_prob=0.0)
    torch.manual_seed(0)
    model = EncoderDecoderModel(config=EncoderDecoderConfig.from_encoder_decoder_configs(
        BertConfig(**kw), BertConfig(**kw, is_decoder=True, add_cross_attention=True)))
    share_embeddings(model, tokenizer)
    return model


@pytest.mark.slow
@pytest.mark.parametrize(("objective", "needed"), [("span", 0.6), ("denoise", 0.9)])
def test_pretraining_a_toy_brings_its_masked_spans_back(objective, needed, tokenizer, tmp_path):
    model = toy_model(tokenizer)
    corpus = (TOY, {"sha256": "toy", "sentences": len(TOY), "words": 0})
    meta = pretrain(toy_config(objective, steps=300), str(tmp_path / "p"), model, tokenizer,
                    corpus, log=lambda _: None)
    losses = [x["loss"] for x in meta["losses"]]
    assert losses[-1] < 0.1 * losses[0], losses
    model.eval()
    special = special_ids(tokenizer)
    back = []  # every two-subword span of every toy sentence, hidden by hand
    for sentence in TOY:
        ids = tokenizer(sentence, add_special_tokens=False)["input_ids"]
        for a in range(1, len(ids) - 2):
            hole = special["sentinels"][0] if objective == "span" else special["mask"]
            source = [special["cls"]] + ids[:a] + [hole] + ids[a + 2:] + [special["sep"]]
            want = [hole] + ids[a:a + 2] if objective == "span" else ids
            got = greedy(model, source, special["cls"], special["sep"], len(want) + 1)
            back.append(got[:len(want)] == want)
    assert np.mean(back) >= needed, f"{sum(back)}/{len(back)}"


def test_the_loss_of_a_batch_is_cross_entropy_by_hand(tokenizer):
    model = tiny_bert(tokenizer).eval()
    special = special_ids(tokenizer)
    encoded = [tokenizer(s, add_special_tokens=False)["input_ids"] for s in TOY]
    inputs = batch(encoded, 0, make_config("span", batch_size=3), special)
    with torch.no_grad():
        logits = model(input_ids=inputs["input_ids"], attention_mask=inputs["attention_mask"],
                       decoder_input_ids=inputs["decoder_input_ids"],
                       decoder_attention_mask=inputs["decoder_attention_mask"]).logits
    terms = [-torch.log_softmax(logits[i, t], -1)[y] for i in range(3)
             for t, y in enumerate(inputs["labels"][i].tolist()) if y != -100]
    assert loss_of(model, inputs).detach().item() == pytest.approx(float(sum(terms) / len(terms)),
                                                          rel=1e-5)
    # the decoder reads the start token then the target, shifted by one
    first = inputs["labels"][0]
    kept = int((first != -100).sum())
    assert inputs["decoder_input_ids"][0, 0] == special["cls"]
    assert inputs["decoder_input_ids"][0, 1:kept].tolist() == first[:kept - 1].tolist()


def test_pretraining_resumes_after_an_interruption_as_if_never_stopped(tokenizer, tmp_path):
    corpus = (TOY, {"sha256": "toy", "sentences": len(TOY), "words": 0})
    config = toy_config("span", steps=6, checkpoint_every=2)
    whole = tiny_bert(tokenizer)
    pretrain(config, str(tmp_path / "whole"), whole, tokenizer, corpus, log=lambda _: None)

    def stop_at_four(line: str) -> None:
        if "step 4/" in line:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        pretrain(config, str(tmp_path / "cut"), tiny_bert(tokenizer), tokenizer, corpus,
                 log=stop_at_four)
    assert read(str(tmp_path / "cut"))[1]["step"] == 4
    resumed = tiny_bert(tokenizer)
    meta = pretrain(config, str(tmp_path / "cut"), resumed, tokenizer, corpus,
                    log=lambda _: None)
    assert meta["step"] == 6
    for (name, a), b in zip(whole.state_dict().items(), resumed.state_dict().values(),
                            strict=True):
        assert torch.allclose(a, b, atol=1e-6), name
    # asked for fewer steps than done: finished at that length, as its metadata says
    meta = pretrain(toy_config("span", steps=5, checkpoint_every=2), str(tmp_path / "cut"),
                    tiny_bert(tokenizer), tokenizer, corpus, log=lambda _: None)
    assert read(str(tmp_path / "cut"))[1]["config"]["steps"] == 5 and meta["step"] == 6
    with pytest.raises(TranslatorError, match="another config or corpus"):
        pretrain(toy_config("denoise", steps=8), str(tmp_path / "cut"), tiny_bert(tokenizer),
                 tokenizer, corpus, log=lambda _: None)
    other = "bf16" if config.precision == "fp32" else "fp32"  # made at the machine's default
    with pytest.raises(TranslatorError, match="another config or corpus"):
        pretrain(toy_config("span", steps=8, checkpoint_every=2, precision=other),
                 str(tmp_path / "cut"), tiny_bert(tokenizer), tokenizer, corpus,
                 log=lambda _: None)


def test_bf16_pretraining_runs_its_matrix_products_in_bfloat16(tokenizer, tmp_path):
    corpus = (TOY, {"sha256": "toy", "sentences": len(TOY), "words": 0})
    dtypes = []
    model = tiny_bert(tokenizer)
    model.get_output_embeddings().register_forward_hook(
        lambda _module, _inputs, out: dtypes.append(out.dtype))
    for precision in ("fp32", "bf16"):
        pretrain(toy_config("span", steps=1, precision=precision), str(tmp_path / precision),
                 model, tokenizer, corpus, log=lambda _: None)
    assert dtypes == [torch.float32, torch.bfloat16]


def test_a_checkpoint_loads_only_with_its_checksum(tokenizer, tmp_path):
    corpus = (TOY, {"sha256": "toy", "sentences": len(TOY), "words": 0})
    folder = str(tmp_path / "p")
    trained = tiny_bert(tokenizer)
    pretrain(toy_config("span", steps=2), folder, trained, tokenizer, corpus, log=lambda _: None)
    fresh = tiny_bert(tokenizer)
    load_weights(fresh, folder)
    assert all(torch.equal(a, b) for a, b in zip(trained.state_dict().values(),
                                                 fresh.state_dict().values(), strict=True))
    path = read(folder)[0]
    weights = os.path.join(path, "model.safetensors")
    with open(weights, "r+b") as f:
        f.seek(os.path.getsize(weights) - 8)
        f.write(b"\x00" * 8)
    with pytest.raises(TranslatorError, match="checksum"):
        load_weights(tiny_bert(tokenizer), folder)
    with pytest.raises(TranslatorError, match="does not exist"):
        load_weights(tiny_bert(tokenizer), str(tmp_path / "none"))


def test_the_corpus_packages_come_with_the_plain_install():
    """Every package of the default corpus is required by goalgebra itself, directly or
    through its requirements, leaving out extras (dev, ray): a plain ``./setup.sh`` then reads
    the same corpus as a development install of the same versions (hypothesis, a test tool,
    once made the two differ)."""
    import re
    from importlib.metadata import PackageNotFoundError, requires

    from goalgebra.translators.pretrain import CORPUS_PACKAGES

    def name(requirement: str) -> str:
        return re.split(r"[\s\[<>=!~;(]", requirement, maxsplit=1)[0].lower().replace("_", "-")
    closure, todo = set(), ["goalgebra"]
    while todo:
        package = todo.pop()
        try:
            needs = requires(package) or []
        except PackageNotFoundError:
            continue
        for r in needs:
            if "extra ==" in r.replace("extra==", "extra =="):
                continue
            if (n := name(r)) not in closure:
                closure.add(n)
                todo.append(n)
    assert set(CORPUS_PACKAGES) <= closure, set(CORPUS_PACKAGES) - closure
