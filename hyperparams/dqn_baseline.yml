# RL Zoo hyperparameters for BaselineDQN (``sb3-bdqn train --algo dqn_baseline``), in RL Zoo's format: the DQN
# of the thesis' comparisons with the thesis' own exponential exploration schedule (SB3's ``dqn`` key, with
# hyperparams/dqn.yml, approximates it by a linear ramp).
# Thesis values: J. E. Tschirner, "Boosted Deep Q-Network", Bachelor thesis, TU Darmstadt, Table 4.1 and section 4.2.
# In all three blocks: one hidden ReLU layer (section 4.1.1), Adam, Huber loss (SB3's DQN); learning starts once
# one batch is collected (section 4.2); one gradient step per environment step (Algorithm 1, lines 9-11);
# tau 1 (a hard copy every C steps, Algorithm 1, line 12; SB3's default).
# Prioritized replay (section 4.2.7): -params "replay_buffer_class:__import__('sb3_bdqn').PrioritizedReplayBuffer"
# "replay_buffer_kwargs:dict(alpha=0.3, eps=0.01)" (RL Zoo evaluates the class name as Python).

# Thesis Swing-Up Pendulum (section 4.1.2): 30 iterations of C = 200 (section 4.2.1, Fig. 4.3)
sb3_bdqn/PendulumSwingUp-v0:
  n_timesteps: 6000                  # 30 iterations x C = 200 (section 4.2.1)
  policy: 'MlpPolicy'                # fully connected Q-network, one output per action (section 4.1.1)
  policy_kwargs: "dict(net_arch=[20])"  # one hidden layer (section 4.1.1); Fig. 4.3 spans 2-20 neurons
  env_wrapper:
    - sb3_bdqn.envs.ScaleReward:       # r / 10 while training only; Monitor (inside) records unscaled returns
        scale: 0.1
  batch_size: 128                    # Table 4.1
  buffer_size: 100000                # Table 4.1
  gamma: 0.95                        # Table 4.1
  learning_rate: 0.003               # Table 4.1
  learning_starts: 128               # learning starts once one batch is collected (section 4.2)
  train_freq: 1                      # one update per environment step (Algorithm 1, line 9)
  gradient_steps: 1                  # one gradient step per update
  target_update_interval: 200        # C (section 4.2.1)
  double_q: False                    # Algorithm 1; Double DQN (section 4.2.5): -params double_q:True
  exploration_schedule_type: 'exponential'  # Table 4.1: eps = eps_fin + (1 - eps_fin) exp(-decay * steps)
  exploration_initial_eps: 1.0       # Table 4.1
  exploration_final_eps: 0.01        # Table 4.1
  exploration_decay: 0.0005          # Table 4.1

# Thesis Mountain Car (sections 4.1.2, 4.2.3): no time limit, trained until 50 episodes are finished (Fig. 4.6)
sb3_bdqn/MountainCarThesis-v0:
  n_timesteps: 300000                # upper bound only: the callback below ends training after 50 episodes
  callback:
    - stable_baselines3.common.callbacks.StopTrainingOnMaxEpisodes:
        max_episodes: 50             # section 4.2.3: "each experiment lasted until the agent had finished 50 episodes"
        verbose: 1
  policy: 'MlpPolicy'                # fully connected Q-network, one output per action (section 4.1.1)
  policy_kwargs: "dict(net_arch=[50])"  # Fig. 4.6 uses 10 and 50 hidden neurons; 50 gave the most consistent results
  batch_size: 128                    # Table 4.1
  buffer_size: 100000                # Table 4.1
  gamma: 0.99                        # Table 4.1
  learning_rate: 0.001               # Table 4.1
  learning_starts: 128               # learning starts once one batch is collected (section 4.2)
  train_freq: 1                      # one update per environment step (Algorithm 1, line 9)
  gradient_steps: 1                  # one gradient step per update
  target_update_interval: 500        # C: Fig. 4.6 compares several C that the text does not list; our choice
  double_q: False                    # Algorithm 1; Double DQN (section 4.2.5): -params double_q:True
  exploration_schedule_type: 'exponential'  # Table 4.1: eps = eps_fin + (1 - eps_fin) exp(-decay * steps)
  exploration_initial_eps: 1.0       # Table 4.1
  exploration_final_eps: 0.01        # Table 4.1
  exploration_decay: 0.00002         # Table 4.1

# Thesis Lunar Lander (sections 4.1.2, 4.2.4): 2,000-step training episodes, greedy evaluation for 500 steps
sb3_bdqn/LunarLanderThesis-v0:
  n_timesteps: 150000                # Fig. 4.7: 250 episodes or about 150,000 steps
  policy: 'MlpPolicy'                # fully connected Q-network, one output per action (section 4.1.1)
  policy_kwargs: "dict(net_arch=[50])"  # Fig. 4.7 compares three sizes that the text does not list; our choice
  batch_size: 400                    # Table 4.1
  buffer_size: 100000                # Table 4.1
  gamma: 0.999                       # Table 4.1
  learning_rate: 0.001               # Table 4.1
  learning_starts: 400               # learning starts once one batch is collected (section 4.2)
  train_freq: 1                      # one update per environment step (Algorithm 1, line 9)
  gradient_steps: 1                  # one gradient step per update
  target_update_interval: 600        # C (section 4.2.4: "DQN performed convincingly with ... C = 600")
  double_q: False                    # Algorithm 1; Double DQN (section 4.2.5): -params double_q:True
  exploration_schedule_type: 'exponential'  # Table 4.1: eps = eps_fin + (1 - eps_fin) exp(-decay * steps)
  exploration_initial_eps: 1.0       # Table 4.1
  exploration_final_eps: 0.01        # Table 4.1
  exploration_decay: 0.00006         # Table 4.1

# LunarLander-v3: the DQN that docs/beyond_the_thesis.md compares BDQN's LunarLander-v3 block with (`dqn_g4` of
# `sb3-bdqn experiment lunar-lander-search`): the same values, RL Zoo's target update interval (250) and gradient
# steps (one per environment step: 4 per 4 environment steps stepped together)
LunarLander-v3:
  n_timesteps: !!float 5e5
  n_envs: 4
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[256])"
  learning_rate: !!float 6.3e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 1000
  gamma: 0.99
  train_freq: 1
  gradient_steps: 4
  target_update_interval: 250
  exploration_fraction: 0.12
  exploration_final_eps: 0.1

# MinAtar Breakout: the DQN that docs/results_images.md compares BDQN's block (hyperparams/bdqn.yml) with; MinAtar's
# network and values (Young and Tian 2019; target network copied every 1000 steps), scaled to a 1e5-step run
sb3_bdqn/MinAtar-Breakout-v1:
  n_timesteps: !!float 1e5
  policy: 'CnnPolicy'
  policy_kwargs: "dict(features_extractor_class=__import__('sb3_bdqn').MinAtarCNN, net_arch=[])"
  learning_rate: !!float 2.5e-4
  batch_size: 32
  buffer_size: 100000
  learning_starts: 5000
  gamma: 0.99
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 1000
  exploration_fraction: 0.25
  exploration_final_eps: 0.05

# RL Zoo's usual environments: the settings of hyperparams/bdqn.yml's blocks (CartPole-v1 and Acrobot-v1: the classic-suite
# blocks of docs/benchmark.md; the others starting points, not tuned), with DQN's
# target update interval C equal to BDQN's boosting interval, so that `--algo dqn_baseline` compares like with like
CartPole-v1:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[256])"
  learning_rate: !!float 2.3e-3
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  gamma: 0.99
  train_freq: 256
  gradient_steps: 512
  target_update_interval: 256
  exploration_fraction: 0.16
  exploration_final_eps: 0.04

Acrobot-v1:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[256])"
  learning_rate: !!float 6.3e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  train_freq: 4
  gradient_steps: 16
  target_update_interval: 250
  exploration_fraction: 0.12
  exploration_final_eps: 0.1

MountainCar-v0:
  n_timesteps: !!float 1.2e5
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[64])"
  learning_rate: !!float 4e-3
  batch_size: 128
  buffer_size: 10000
  learning_starts: 1000
  gamma: 0.98
  train_freq: 16
  gradient_steps: 8
  target_update_interval: 2000
  exploration_fraction: 0.2
  exploration_final_eps: 0.07

# Atari Pong: SB3's Atari wrappers and 4 stacked frames, NatureCNN, RL Zoo's DQN `atari` values except the target
# update interval, which is BDQN's C (10000; RL Zoo's DQN copies every 1000 steps)
PongNoFrameskip-v4:
  env_wrapper:
    - stable_baselines3.common.atari_wrappers.AtariWrapper
  frame_stack: 4
  n_timesteps: !!float 1e6
  policy: 'CnnPolicy'
  buffer_size: 100000
  learning_rate: !!float 1e-4
  batch_size: 32
  learning_starts: 100000
  target_update_interval: 10000
  train_freq: 4
  gradient_steps: 1
  exploration_fraction: 0.1
  exploration_final_eps: 0.01
