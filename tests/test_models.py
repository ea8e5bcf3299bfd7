"""Building, saving and loading translators, and the commands that use them."""

import hashlib
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from goalgebra.translators.missions import TranslatorError
from goalgebra.translators.models import load_translator, save_translator
from goalgebra.translators.pointer import PointerConfig, PointerTranslator
from goalgebra.translators.reading import ROLES, PhraseReader, load_reader
from goalgebra.translators.seq2seq import Seq2SeqConfig, Seq2SeqTranslator
from tests.conftest import MISSION, cli, one_line_error, refused_here, tiny_bert


def version_of(folder) -> str:
    names = sorted(n for n in os.listdir(folder) if n.startswith("ckpt-"))
    return os.path.join(folder, names[-1])


def forge(folder, name: str, data: bytes) -> None:
    """Replace a file of a saved translator and record its new checksum, as a careful forger
    (or a buggy tool) would: only the contents can tell it apart."""
    version = version_of(folder)
    with open(os.path.join(version, name), "wb") as f:
        f.write(data)
    manifest_path = os.path.join(version, "manifest.json")
    manifest = json.loads(Path(manifest_path).read_text())
    manifest["files"][name] = hashlib.sha256(data).hexdigest()
    with open(manifest_path, "w") as f:
        json.dump(manifest, f)


@pytest.fixture()
def saved(tokenizer, tmp_path):
    tr = Seq2SeqTranslator(tiny_bert(tokenizer), tokenizer, Seq2SeqConfig(model="tiny-bert"))
    folder = str(tmp_path / "t")
    save_translator(tr, folder, [{"mission": MISSION}])
    return tr, folder


def test_a_saved_translator_reads_back_the_same(saved):
    tr, folder = saved
    loaded, meta = load_translator(folder)
    assert load_reader(folder) is None  # not a phrase translator: read as it trains
    assert loaded.translate(MISSION) == tr.translate(MISSION)
    assert meta["history"] == [{"mission": MISSION}] and meta["config"]["model"] == "tiny-bert"


def test_a_second_save_adds_a_version_and_keeps_one(saved):
    tr, folder = saved
    save_translator(tr, folder, [])
    assert [n for n in os.listdir(folder) if n.startswith("ckpt-")] == ["ckpt-000002"]
    assert load_translator(folder)[1]["history"] == []


@pytest.mark.slow
@pytest.mark.parametrize("how, message", [
    ("tampered", "does not match its recorded checksum"),
    ("no tokenizer", "tokenizer.json is missing"),
    ("config", "setting 'distinct' cannot be 'abc'"),
    ("json", "is corrupt"),
    ("design", "unknown design 'magic'"),
    ("nan", "non-finite weights"),
    ("not weights", "does not load"),
])
def test_broken_translators_are_refused_in_one_line(saved, how, message):
    _, folder = saved
    version = version_of(folder)
    meta = json.loads(Path(version, "translator.json").read_text())
    if how == "tampered":
        with open(os.path.join(version, "model.safetensors"), "r+b") as f:
            f.seek(-5, 2)
            f.write(b"xxxxx")
    elif how == "no tokenizer":
        os.unlink(os.path.join(version, "tokenizer.json"))
    elif how == "config":
        meta["config"]["distinct"] = "abc"
        forge(folder, "translator.json", json.dumps(meta).encode())
    elif how == "json":
        forge(folder, "translator.json", b"[1, 2, 3]")
    elif how == "design":
        meta["config"]["design"] = "magic"
        forge(folder, "translator.json", json.dumps(meta).encode())
    elif how in ("nan", "not weights"):
        from safetensors.torch import load_file, save_file

        path = os.path.join(version, "model.safetensors")
        weights = load_file(path)
        name = next(iter(weights))
        weights[name] = weights[name] * float("nan") if how == "nan" else torch.zeros(3)
        save_file(weights, path)
        forge(folder, "model.safetensors", Path(path).read_bytes())
    with pytest.raises(TranslatorError, match=message):
        load_translator(folder)
    if how in ("tampered", "nan"):  # and the commands say it in one line
        one_line_error(cli("translate", "--model", folder, MISSION), message)
        one_line_error(cli("follow", MISSION, "--model", folder), message)


def test_a_pointer_translator_reads_back_the_same(encoder, tmp_path):
    torch.manual_seed(0)
    tr = PointerTranslator(*encoder, PointerConfig(coverage=5.0))
    with torch.no_grad():
        tr.model.step.add_(torch.randn_like(tr.model.step))  # weights unlike a fresh one's
    save_translator(tr, str(tmp_path / "saved"), [])
    back, meta = load_translator(str(tmp_path / "saved"))
    assert meta["config"]["design"] == "mix" and type(back) is type(tr)
    assert back.model.coverage == 5.0 and back.distinct
    for mission in ("pick up the red ball", "grab the grey key", "pick up the red sphere"):
        assert back.translate(mission) == pytest.approx(tr.translate(mission))
    weights = os.path.join(version_of(str(tmp_path / "saved")), "model.safetensors")
    assert os.path.getsize(weights) < 3e6  # the decoder alone; the frozen MiniLM is ~91 MB


@pytest.mark.slow
def test_a_translator_saved_against_minilm_keeps_what_it_changed_and_checks_its_base(
        encoder, tmp_path):
    """Only weights unlike MiniLM's are written; a changed encoder weight is one of them, and
    a checkpoint recorded against other MiniLM weights is refused in one line."""
    import copy

    torch.manual_seed(0)
    bert, tok = encoder
    tr = PointerTranslator(copy.deepcopy(bert), tok, PointerConfig())
    with torch.no_grad():  # as a fine-tune with frozen=none would
        tr.model.encoder.encoder.layer[0].output.dense.bias.add_(0.5)
    folder = str(tmp_path / "saved")
    save_translator(tr, folder, [])
    meta = json.loads(Path(version_of(folder), "translator.json").read_text())
    assert "encoder.encoder.layer.0.output.dense.bias" not in meta["minilm"]["tensors"]
    assert "encoder.embeddings.word_embeddings.weight" in meta["minilm"]["tensors"]
    back, _ = load_translator(folder)
    assert torch.equal(back.model.encoder.encoder.layer[0].output.dense.bias,
                       tr.model.encoder.encoder.layer[0].output.dense.bias)
    assert torch.equal(back.model.encoder.embeddings.word_embeddings.weight,
                       bert.embeddings.word_embeddings.weight)
    forged = json.loads(json.dumps(meta))
    forged["minilm"]["tensors"].append("encoder.pooler.dense.weight")  # MiniLM has it; not ours
    forge(folder, "translator.json", json.dumps(forged).encode())
    with pytest.raises(TranslatorError, match="a bad 'minilm' entry"):
        load_translator(folder)
    meta["minilm"]["sha256"] = "0" * 64
    forge(folder, "translator.json", json.dumps(meta).encode())
    with pytest.raises(TranslatorError, match="saved against other MiniLM weights"):
        load_translator(folder)
    one_line_error(cli("translate", "--model", folder, MISSION), "other MiniLM weights")
    random = PointerTranslator(bert, tok, PointerConfig(init="random"))
    save_translator(random, str(tmp_path / "random"), [])  # its encoder is its own: all saved
    assert "minilm" not in json.loads(Path(version_of(str(tmp_path / "random")),
                                           "translator.json").read_text())


@pytest.mark.slow
def test_finetune_translate_and_follow_cli_with_the_papers_model_path(tiny_t5_dir, tmp_path):
    """A tiny random T5 through from_pretrained, as T5-small would be."""
    out = str(tmp_path / "ft")
    result = cli("finetune", "--design", "seq2seq", "--mission", MISSION, "--model",
                 tiny_t5_dir, "--out", out, "--max-steps", "3", "--check-every", "3", "--quiet")
    assert result.returncode == 0, result.stderr
    assert "in 3 steps (24 samples)" in result.stdout or "in 0 steps" in result.stdout
    one_line_error(cli("finetune", "--mission", MISSION, "--out", out),
                   "already holds a translator")
    more = cli("finetune", "--mission", "pick up the blue key", "--from", out, "--out", out,
               "--max-steps", "2", "--check-every", "2", "--quiet")
    assert more.returncode == 0, more.stderr
    assert len(load_translator(out)[1]["history"]) == 2
    translated = cli("translate", "--model", out, MISSION)
    assert translated.returncode == 0 and "\t" in translated.stdout
    followed = cli("follow", MISSION, "--model", out)
    assert followed.returncode in (0, 2), followed.stderr  # 2: an unsatisfiable translation
    assert "Traceback" not in followed.stderr


@pytest.mark.slow
def test_a_plain_finetune_makes_a_translator_of_the_whole_language(tmp_path):
    """finetune's default preset is ``extended``: the phrase translator, read by translate and
    follow on missions it was not trained on."""
    out = str(tmp_path / "best")
    result = cli("finetune", "--mission", "pick up a box that is not red", "--out", out,
                 "--quiet")
    assert result.returncode == 0, result.stderr
    assert "solved in" in result.stdout and "not solved" not in result.stdout
    assert json.loads(Path(out, "ckpt-000001", "translator.json").read_text())[
        "config"]["design"] == "phrase"
    result = cli("translate", "--model", out, "pick up a green key")
    assert result.returncode == 0, result.stderr
    assert set(result.stdout.split("\t")[0].split(" and ")) == {"pickup_green", "pickup_key"}
    one_line_error(cli("translate", "--model", out, "pick up the green key"),  # "the": not in
                   "cannot read 'the' in 'pick up the green key': no mission it was trained on")
    result = cli("follow", "pick up a key that is not blue", "--model", out, "--seed", "1")
    assert result.returncode == 0, result.stderr
    assert "expression: pickup_key and not pickup_blue" in result.stdout
    one_line_error(cli("follow", "pick up a red or blue key", "--model", out),
                   "read 'or' in 'pick up a red or blue key' confidently")  # never trained on
    # a mission in time: cut into stages, each read by the translator, acted on in turn
    mission = "pick up a box that is not red after you pick up a green key"
    result = cli("translate", "--model", out, mission)
    assert result.returncode == 0, result.stderr
    from goalgebra.core.sequences import sequence_masks

    assert sequence_masks(result.stdout.split("\t")[0]) == sequence_masks(
        "pickup_green and pickup_key then pickup_box and not pickup_red")
    result = cli("follow", mission, "--model", out)
    assert result.returncode == 0, result.stderr
    assert "stages:     2 of 2 done" in result.stdout
    one_line_error(cli("follow", "pick up a green key, then a red or blue key", "--model",
                       out), "confidently")


@pytest.mark.parametrize("args, message", [
    (["finetune", "--update", "paper", "--mission", MISSION, "--out", "x"], "--design seq2seq"),
    (["finetune", "--design", "seq2seq", "--coverage", "1", "--mission", MISSION, "--out", "x"],
     "--coverage is not an option of --design seq2seq"),
    (["finetune", "--mission", "pick up the pink ball", "--out", "x"], "unknown word 'pink'"),
    (["translate", "--model", "/no/such/folder", MISSION], "does not exist"),
    (["follow", MISSION, "--model", "/no/such/folder"], "no translator in /no/such/folder"),
])
def test_bad_translator_options_get_one_line(args, message, capsys):
    refused_here(capsys, args, message)


@pytest.fixture(scope="module")
def phrase_folder(tmp_path_factory):
    """A phrase translator on the pretrained MiniLM whose lexicon has been moved (as a
    fine-tune moves it), saved."""
    from goalgebra.translators.models import build_translator
    from goalgebra.translators.phrase import PhraseConfig

    torch.manual_seed(0)
    tr = build_translator(PhraseConfig())
    with torch.no_grad():
        tr.model.lexicon.weight.normal_(0, 0.5)
    folder = str(tmp_path_factory.mktemp("phrase") / "t")
    save_translator(tr, folder, [])
    return folder


READ_BACK = ["pick up the red ball", "pick up a ball that is not red", "fetch any key or a "
             "green box", "Pick up THE purple thing!", "grab the chartreuse key", "pick up the",
             "pick up a box, or the blue ball"]


def test_a_phrase_translator_loaded_for_reading_reads_as_the_whole_one(phrase_folder):
    """In numpy (the word embeddings alone, from the MiniLM file; tokenizers' own reader):
    the same role probabilities to float rounding, and the same readings and refusals as the
    model that trains; its agreement drawn by numpy's generator (torch's there) agrees to
    sampling noise, and its draws follow the role probabilities."""
    full, _ = load_translator(phrase_folder)
    reader = load_reader(phrase_folder)
    assert isinstance(reader, PhraseReader)

    def outcome(tr, mission):
        try:
            tr.check_readable(mission)
            text, p = tr.translate(mission)
            return text, round(p, 5)
        except TranslatorError as error:
            return re.sub(r"\d+% of sampled", "N% of sampled", str(error))
    for mission in READ_BACK:
        assert outcome(reader, mission) == outcome(full, mission), mission
        if "chartreuse" not in mission and mission != "pick up the":
            np.testing.assert_allclose(reader.role_probs(mission), full.role_probs(mission),
                                       atol=1e-6)
            assert abs(reader.confidence(mission) - full.confidence(mission)) < 0.1, mission
    mission = "pick up a box, or the blue ball"
    drawn = np.array(reader.sampled_roles(mission, 20_000, seed=3))  # [n, T]
    shares = np.stack([(drawn == r).mean(0) for r in range(len(ROLES))], -1)
    np.testing.assert_allclose(shares, reader.role_probs(mission), atol=0.015)
    with pytest.raises(TranslatorError, match="for reading only cannot be saved"):
        save_translator(reader, phrase_folder, [])


def test_reading_a_phrase_translator_imports_neither_torch_nor_transformers(phrase_folder):
    import subprocess
    import sys

    code = ("import sys; from goalgebra.translators.reading import load_reader; "
            f"r = load_reader({phrase_folder!r}); r.confidence('pick up the red ball'); "
            "print(r.translate('pick up the red ball')[0], 'torch' in sys.modules, "
            "'transformers' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    assert out.stdout.split()[-2:] == ["False", "False"]


def test_a_phrase_translator_for_reading_checks_its_minilm_base(phrase_folder, tmp_path):
    import shutil

    folder = str(tmp_path / "copy")
    shutil.copytree(phrase_folder, folder)
    meta = json.loads(Path(version_of(folder), "translator.json").read_text())
    meta["minilm"]["sha256"] = "0" * 64
    forge(folder, "translator.json", json.dumps(meta).encode())
    with pytest.raises(TranslatorError, match="other MiniLM weights"):
        load_reader(folder)
    forge(folder, "tokenizer.json", b"{not json")
    with pytest.raises(TranslatorError, match="cannot load the translator"):
        load_reader(folder)
