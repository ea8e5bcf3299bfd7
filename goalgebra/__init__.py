"""goalgebra: follow language instructions by composing value functions with Boolean algebra."""

from goalgebra.env import register_envs

register_envs()
