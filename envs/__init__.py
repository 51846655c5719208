"""The paper's environments, registered with gymnasium on import.

``gym.make("IMaze-9-v0")`` works after ``import envs`` (or ``import sb3_ald``), and
``gym.make("envs:IMaze-9-v0")`` works with no import at all.
"""

from gymnasium.envs.registration import register, registry

from envs.imaze import IMazeEnv
from envs.metafetch import MetaFetchEnv

ENV_IDS = ("IMaze-9-v0", "IMaze-15-v0", "MetaFetch-3-v0", "MetaFetch-4-v0")

for _size in (9, 15):
    if f"IMaze-{_size}-v0" not in registry:
        register(id=f"IMaze-{_size}-v0", entry_point="envs.imaze:IMazeEnv", kwargs={"size": _size})
for _k in (3, 4):
    if f"MetaFetch-{_k}-v0" not in registry:
        register(
            id=f"MetaFetch-{_k}-v0", entry_point="envs.metafetch:MetaFetchEnv", kwargs={"num_objects": _k}
        )

__all__ = ["ENV_IDS", "IMazeEnv", "MetaFetchEnv"]
