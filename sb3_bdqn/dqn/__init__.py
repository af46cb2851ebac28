from sb3_bdqn.dqn.dqn import BaselineDQN
from stable_baselines3.dqn.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["BaselineDQN", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
