"""The registered gymnasium ids of the PickUpObj room and its sequential form.

``import goalgebra`` registers them without importing gymnasium itself (~0.25 s, numpy
included, that ``goalgebra parse`` does not need): if gymnasium is already imported they are
registered at once, else the moment it is imported (``register_when_imported``). The room
itself (minigrid) is imported when an id is first made."""

import importlib.abc
import importlib.util
import sys

ENTRY_POINT = "goalgebra.core.env:PickUpObjEnv"
SEQUENCE_ENTRY_POINT = "goalgebra.core.env:PickUpSeqEnv"
REGISTERED: dict[str, dict] = {
    "goalgebra/PickUpObj-v0": {"num_distractors": 1},
    "goalgebra/PickUpObj-4Dist-v0": {"num_distractors": 4},
    "goalgebra/PickUpObjRGB-v0": {"num_distractors": 1, "obs_type": "rgb"},
    "goalgebra/PickUpObjRGB-4Dist-v0": {"num_distractors": 4, "obs_type": "rgb"},
    "goalgebra/PickUpSeq-v0": {"num_distractors": 1},
    "goalgebra/PickUpSeq-4Dist-v0": {"num_distractors": 4},
    "goalgebra/PickUpSeqRGB-v0": {"num_distractors": 1, "obs_type": "rgb"},
}


def register_envs() -> None:
    import gymnasium as gym

    for env_id, kwargs in REGISTERED.items():
        if env_id not in gym.registry:
            entry = SEQUENCE_ENTRY_POINT if "PickUpSeq" in env_id else ENTRY_POINT
            gym.register(env_id, entry_point=entry, kwargs=kwargs)


class _AfterGymnasium(importlib.abc.MetaPathFinder):
    """Finds gymnasium as the other finders do, and registers the ids once it has run."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)  # one shot; the lookup below must not find this finder
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        run = spec.loader.exec_module

        def run_then_register(module) -> None:
            run(module)
            register_envs()
        spec.loader.exec_module = run_then_register
        return spec


def register_when_imported() -> None:
    """Register the ids now if gymnasium is imported, else as soon as it is."""
    if "gymnasium" in sys.modules:
        register_envs()
    elif not any(isinstance(f, _AfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterGymnasium())
