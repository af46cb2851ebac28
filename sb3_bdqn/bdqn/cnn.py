"""
Boosted DQN with a features extractor per member (``CnnPolicy`` for images, ``MultiInputPolicy`` with image keys).

The policy is in :mod:`sb3_bdqn.bdqn.policies`, its networks in :mod:`sb3_bdqn.bdqn.networks` and the fused ensembles
of members in :mod:`sb3_bdqn.bdqn.member_ensemble`; this module gathers their names.
"""

from sb3_bdqn.bdqn.member_ensemble import FusedMemberEnsemble, MemberNetwork, PackedObservations, SharedExtractorEnsemble
from sb3_bdqn.bdqn.networks import MemberBoostedQNetwork, MemberTargetNetwork, SharedExtractorBoostedQNetwork
from sb3_bdqn.bdqn.policies import CnnBoostedQPolicy, CnnPolicy

__all__ = [
    "CnnBoostedQPolicy",
    "CnnPolicy",
    "FusedMemberEnsemble",
    "MemberBoostedQNetwork",
    "MemberNetwork",
    "MemberTargetNetwork",
    "PackedObservations",
    "SharedExtractorBoostedQNetwork",
    "SharedExtractorEnsemble",
]
