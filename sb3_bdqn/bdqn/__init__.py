from sb3_bdqn.bdqn.bdqn import BDQN
from sb3_bdqn.bdqn.policies import (
    BoostedQNetwork,
    BoostedQPolicy,
    BoostedTargetNetwork,
    FusedEnsemble,
    MlpPolicy,
    MultiInputBoostedQPolicy,
    MultiInputPolicy,
)

__all__ = [
    "BDQN",
    "BoostedQNetwork",
    "BoostedQPolicy",
    "BoostedTargetNetwork",
    "FusedEnsemble",
    "MlpPolicy",
    "MultiInputBoostedQPolicy",
    "MultiInputPolicy",
]
