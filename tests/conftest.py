import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # no model hub: every model here is local

import numpy as np
import pytest
from hypothesis import settings
from hypothesis import strategies as st

from goalgebra.algebra import PRIMITIVES, And, Not, Or, Prim
from goalgebra.env import PickUpObjEnv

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
