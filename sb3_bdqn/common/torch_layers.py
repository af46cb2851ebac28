"""Features extractors for image observations."""

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

__all__ = ["MinAtarCNN"]


class MinAtarCNN(BaseFeaturesExtractor):
    """
    The network of MinAtar's DQN baseline (K. Young and T. Tian, 2019, https://arxiv.org/abs/1903.03176): one 3 x 3
    convolution with 16 filters (stride 1, no padding), ReLU, and a fully connected layer with ReLU. For the small
    images of MinAtar (``[channels, 10, 10]``), where SB3's ``NatureCNN`` (an 8 x 8 first filter with stride 4) does not fit.

    :param observation_space: Image observation space, channels first
    :param features_dim: Number of features (units of the fully connected layer)
    :param n_filters: Number of filters of the convolution
    :param normalized_image: Whether the images are already normalized (see SB3's ``NatureCNN``)
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        features_dim: int = 128,
        n_filters: int = 16,
        normalized_image: bool = False,
    ) -> None:
        if not is_image_space(observation_space, check_channels=False, normalized_image=normalized_image):
            raise ValueError(f"MinAtarCNN needs image observations (uint8, channels first), got {observation_space}")
        super().__init__(observation_space, features_dim)
        n_channels, height, width = observation_space.shape
        if height < 3 or width < 3:
            raise ValueError(f"MinAtarCNN needs images of at least 3 x 3 pixels, got {observation_space.shape}")
        self.cnn = nn.Sequential(nn.Conv2d(n_channels, n_filters, kernel_size=3, stride=1), nn.ReLU(), nn.Flatten())
        self.linear = nn.Sequential(nn.Linear(n_filters * (height - 2) * (width - 2), features_dim), nn.ReLU())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(self.cnn(observations))
