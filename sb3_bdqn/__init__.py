"""Boosted Deep Q-Network (BDQN) for Stable-Baselines3."""

# Importing the package registers the thesis environments with gymnasium
from sb3_bdqn import envs  # noqa: F401
from sb3_bdqn.bdqn import (
    BDQN,
    BoostedQPolicy,
    CnnPolicy,
    EnsembleMemoryWarning,
    FusedEnsemble,
    MlpPolicy,
    MultiInputBoostedQPolicy,
    MultiInputPolicy,
    NonFiniteError,
)
from sb3_bdqn.common.buffers import PrioritizedReplayBuffer
from sb3_bdqn.common.indexed_buffers import IndexedDictReplayBuffer, IndexedNStepReplayBuffer, IndexedReplayBuffer
from sb3_bdqn.common.torch_layers import MinAtarCNN
from sb3_bdqn.dqn import BaselineDQN
from sb3_bdqn.version import __version__

__all__ = [
    "BDQN",
    "BaselineDQN",
    "BoostedQPolicy",
    "CnnPolicy",
    "EnsembleMemoryWarning",
    "FusedEnsemble",
    "IndexedDictReplayBuffer",
    "IndexedNStepReplayBuffer",
    "IndexedReplayBuffer",
    "MinAtarCNN",
    "MlpPolicy",
    "MultiInputBoostedQPolicy",
    "MultiInputPolicy",
    "NonFiniteError",
    "PrioritizedReplayBuffer",
    "__version__",
]
