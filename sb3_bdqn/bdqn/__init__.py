from sb3_bdqn.bdqn.bdqn import BDQN
from sb3_bdqn.bdqn.memory_budget import EnsembleMemoryWarning
from sb3_bdqn.bdqn.non_finite import NonFiniteError
from sb3_bdqn.bdqn.observation_guard import ObservationGuard
from sb3_bdqn.bdqn.ensemble import FusedEnsemble
from sb3_bdqn.bdqn.member_ensemble import FusedMemberEnsemble
from sb3_bdqn.bdqn.networks import BoostedQNetwork, BoostedTargetNetwork, MemberBoostedQNetwork
from sb3_bdqn.bdqn.policies import (
    BoostedQPolicy,
    CnnBoostedQPolicy,
    CnnPolicy,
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
