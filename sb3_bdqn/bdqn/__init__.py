from sb3_bdqn.bdqn.bdqn import BDQN
from sb3_bdqn.bdqn.guards import EnsembleMemoryWarning, NonFiniteError, ObservationGuard
from sb3_bdqn.bdqn.cnn import CnnBoostedQPolicy, CnnPolicy, FusedMemberEnsemble, MemberBoostedQNetwork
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
    "CnnBoostedQPolicy",
    "CnnPolicy",
    "EnsembleMemoryWarning",
    "FusedEnsemble",
    "FusedMemberEnsemble",
    "MemberBoostedQNetwork",
    "MlpPolicy",
    "MultiInputBoostedQPolicy",
    "MultiInputPolicy",
    "NonFiniteError",
    "ObservationGuard",
]
