"""The registered gymnasium ids of the PickUpObj room. Registering imports gymnasium only:
the room itself (minigrid) is imported when an id is first made, so ``import goalgebra`` stays
light."""

import gymnasium as gym

ENTRY_POINT = "goalgebra.core.env:PickUpObjEnv"
REGISTERED: dict[str, dict] = {
    "goalgebra/PickUpObj-v0": {"num_distractors": 1},
    "goalgebra/PickUpObj-4Dist-v0": {"num_distractors": 4},
    "goalgebra/PickUpObjRGB-v0": {"num_distractors": 1, "obs_type": "rgb"},
    "goalgebra/PickUpObjRGB-4Dist-v0": {"num_distractors": 4, "obs_type": "rgb"},
}


def register_envs() -> None:
    for env_id, kwargs in REGISTERED.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=ENTRY_POINT, kwargs=kwargs)
