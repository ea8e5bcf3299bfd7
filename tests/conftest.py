import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # no model hub: every model here is local

import numpy as np
import pytest
from hypothesis import settings
from hypothesis import strategies as st

from goalgebra.core.algebra import NUM_GOALS, PRIMITIVES, VALUE_FUNCTIONS, And, Not, Or, Prim
from goalgebra.core.env import NUM_ACTIONS, PickUpObjEnv

settings.register_profile("ci", derandomize=True, deadline=None, max_examples=100)
settings.load_profile("ci")

primitives = st.sampled_from(PRIMITIVES).map(Prim)
expressions = st.recursive(
    primitives,
    lambda inner: st.one_of(
        inner.map(Not),
        st.tuples(inner, inner).map(lambda t: And(*t)),
        st.tuples(inner, inner).map(lambda t: Or(*t)),
    ),
    max_leaves=8,
)


def random_states(num_distractors: int, rooms: int, seed: int, walk: int = 6):
    """Symbolic observations of seeded rooms, the agent moved by a few random turns and moves
    so that states other than the start are covered."""
    rng = np.random.default_rng(seed)
    env = PickUpObjEnv(num_distractors=num_distractors)
    obs, present = [], []
    for i in range(rooms):
        o, info = env.reset(seed=seed * 1000 + i)
        for _ in range(int(rng.integers(walk + 1))):
            o2, _, terminated, truncated, _ = env.step(int(rng.integers(3)))  # left/right/forward
            o = o2
        obs.append(o)
        present.append(info["goals_present"])
    return np.stack(obs), np.stack(present)


@pytest.fixture(scope="session")
def states():
    a = random_states(1, 40, seed=1)
    b = random_states(4, 40, seed=2)
    return np.concatenate([a[0], b[0]]), np.concatenate([a[1], b[1]])


# --- translators: the real MiniLM tokenizer, tiny random models ----------------------------

MISSION = "pick up the red ball"


@pytest.fixture(scope="session")
def tokenizer():
    from transformers import AutoTokenizer

    from goalgebra.translators.models import minilm_path

    return AutoTokenizer.from_pretrained(minilm_path())


def tiny_bert(tokenizer, layers: int = 1):
    """A tiny random BERT encoder-decoder with MiniLM's vocabulary."""
    import torch
    from transformers import BertConfig, EncoderDecoderConfig, EncoderDecoderModel

    kw = dict(vocab_size=tokenizer.vocab_size, hidden_size=32, num_hidden_layers=layers,
              num_attention_heads=2, intermediate_size=64)
    torch.manual_seed(0)
    config = EncoderDecoderConfig.from_encoder_decoder_configs(
        BertConfig(**kw), BertConfig(**kw, is_decoder=True, add_cross_attention=True))
    model = EncoderDecoderModel(config=config)
    model.config.decoder_start_token_id = tokenizer.cls_token_id
    model.config.pad_token_id = tokenizer.pad_token_id
    return model


@pytest.fixture(scope="session")
def tiny_t5_dir(tokenizer, tmp_path_factory):
    """A tiny random T5 saved as a local folder, loaded back through from_pretrained (the
    path the paper's T5-small takes where its weights are at hand)."""
    import torch
    from transformers import T5Config, T5ForConditionalGeneration

    folder = tmp_path_factory.mktemp("tiny-t5")
    torch.manual_seed(0)
    config = T5Config(vocab_size=tokenizer.vocab_size, d_model=32, d_ff=64, num_layers=1,
                      num_heads=2, d_kv=16, decoder_start_token_id=0, pad_token_id=0,
                      eos_token_id=tokenizer.sep_token_id)
    T5ForConditionalGeneration(config).save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    return str(folder)


@pytest.fixture(scope="session")
def encoder():
    """The pretrained MiniLM encoder and its tokenizer, as the pointer translator reads them."""
    from transformers import AutoTokenizer, BertModel

    from goalgebra.translators.models import minilm_path

    path = minilm_path()
    return BertModel.from_pretrained(path, add_pooling_layer=False), \
        AutoTokenizer.from_pretrained(path)


def cli(*args, timeout: int = 600):
    """Run the goalgebra command in a subprocess."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "goalgebra.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def one_line_error(result, message: str) -> None:
    """Exit status 2, no traceback, one line on stderr that holds ``message``."""
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr


@pytest.fixture(scope="session")
def small_run(tmp_path_factory):
    """A short default-preset run in a small room (5 x 5, 3 x 3 inside)."""
    import torch

    from goalgebra.values.dqn import make_config
    from goalgebra.values.dqn_run import train

    run = str(tmp_path_factory.mktemp("runs") / "small")
    torch.manual_seed(0)
    config = make_config(room_size=5, max_steps=12_000, eps_steps=6_000, eval_every=6_000,
                         checkpoint_every=6_000, eval_episodes=10, updates_per_step=2, seed=0)
    learners = train(config, run, progress=False, log=lambda _: None)
    return run, config, learners


def refused_here(capsys, args: list[str], message: str) -> None:
    """The command run in this process (no start-up cost) ends with exit status 2 and one line
    on stderr holding ``message``; an uncaught error would fail the test itself."""
    from goalgebra.cli import main

    assert main(args) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines


class DoneIsBest:
    """Value functions that rate `done` (a no-op) above every other action, then forward."""

    def __init__(self, obs_type):
        self.obs_type = obs_type

    def __call__(self, obs, present=None, names=None):
        import torch  # (conftest stays light: most tests never load torch)

        q = torch.zeros(len(obs), NUM_GOALS, NUM_ACTIONS)
        q[:, :, 6], q[:, :, 2] = 2.0, 1.0
        return {name: q for name in VALUE_FUNCTIONS}
