"""goalgebra: follow language instructions by composing value functions with Boolean algebra.

    import goalgebra                 # registers goalgebra/PickUpObj-v0 and friends
    task = goalgebra.parse("pickup_ball and not pickup_red")
    policy = goalgebra.ComposedPolicy(goalgebra.ExactValues(), task)

The stages are subpackages, each importing only those before it: ``core`` (algebra, room,
rollouts), ``values``, ``translators``, ``experiments``. The public names below are loaded on
first use, so that ``import goalgebra`` (and ``goalgebra parse``) imports neither torch nor
gymnasium.
"""

from importlib import import_module

from goalgebra.core.registry import register_when_imported

register_when_imported()  # the gymnasium ids, registered when gymnasium is imported

_PUBLIC = {
    "parse": "goalgebra.core.algebra", "describe": "goalgebra.core.algebra",
    "goal_indices": "goalgebra.core.algebra", "equivalent": "goalgebra.core.algebra",
    "parse_sequence": "goalgebra.core.algebra",
    "describe_sequence": "goalgebra.core.sequences",
    "parse_sequence_mission": "goalgebra.core.sequences",
    "PickUpObjEnv": "goalgebra.core.env", "Rewards": "goalgebra.core.env",
    "PickUpSeqEnv": "goalgebra.core.env",
    "SequencePolicy": "goalgebra.values.stages", "fewest_steps": "goalgebra.values.stages",
    "ComposedPolicy": "goalgebra.values.compose", "compose": "goalgebra.values.compose",
    "ExactValues": "goalgebra.values.exact",
    "build_translator": "goalgebra.translators.models",
    "load_translator": "goalgebra.translators.models",
    "save_translator": "goalgebra.translators.models",
    "load_reader": "goalgebra.translators.reading",
}
__all__ = sorted(_PUBLIC)


def __getattr__(name: str):
    if name in _PUBLIC:
        return getattr(import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'goalgebra' has no attribute {name!r}")
