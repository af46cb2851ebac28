from sb3_bdqn.common.buffers import PrioritizedReplayBuffer, PrioritizedReplayBufferSamples
from sb3_bdqn.common.sum_tree import SumTree

__all__ = ["PrioritizedReplayBuffer", "PrioritizedReplayBufferSamples", "SumTree"]
