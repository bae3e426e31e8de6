"""The feature extractor of the Crafter benchmark's agents (the pixel view and the inventory)."""

from typing import Dict

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

# ----------------------------------------------------------------------------------------------------------------
# Network
# ----------------------------------------------------------------------------------------------------------------


class CrafterExtractor(BaseFeaturesExtractor):
    """
    A small features extractor for Crafter's ``Dict`` observation, cheap enough for CPU training: a two-layer CNN on
    ``pov`` (4x4 stride 4, then 3x3 stride 2: one cell of crafter's 9x9 view is about 7 pixels) and a linear layer on
    the inventory counts (scaled by 1/9, their maximum), concatenated.

    :param observation_space: The ``Dict`` space (``pov`` channel-first, as SB3 transposes it; ``inventory``).
    :param cnn_features: Output size of the image branch.
    :param inventory_features: Output size of the inventory branch.
    """

    def __init__(self, observation_space: spaces.Dict, cnn_features: int = 128, inventory_features: int = 32) -> None:
        if not isinstance(observation_space, spaces.Dict) or set(observation_space.spaces) != {"pov", "inventory"}:
            raise ValueError(f"CrafterExtractor needs Crafter's Dict(pov, inventory) observation, got {observation_space}")
        pov = observation_space.spaces["pov"]
        inventory = observation_space.spaces["inventory"]
        assert pov.shape is not None and inventory.shape is not None
        super().__init__(observation_space, cnn_features + inventory_features)
        channels = pov.shape[0]
        self.cnn = th.nn.Sequential(
            th.nn.Conv2d(channels, 16, kernel_size=4, stride=4),
            th.nn.ReLU(),
            th.nn.Conv2d(16, 32, kernel_size=3, stride=2),
            th.nn.ReLU(),
            th.nn.Flatten(),
        )
        with th.no_grad():
            flat = self.cnn(th.zeros(1, *pov.shape)).shape[1]
        self.cnn_head = th.nn.Sequential(th.nn.Linear(flat, cnn_features), th.nn.ReLU())
        self.inventory_head = th.nn.Sequential(th.nn.Linear(inventory.shape[0], inventory_features), th.nn.ReLU())

    def forward(self, observations: Dict[str, th.Tensor]) -> th.Tensor:
        image = self.cnn_head(self.cnn(observations["pov"]))  # SB3 scales images to [0, 1]
        inventory = self.inventory_head(observations["inventory"] / 9.0)
        return th.cat([image, inventory], dim=1)
