# RL Zoo hyperparameters for BDQN (``sb3-bdqn train --algo bdqn``), in RL Zoo's format.
# Thesis values: J. E. Tschirner, "Boosted Deep Q-Network", Bachelor thesis, TU Darmstadt, Table 4.1 and section 4.2.
# In all three thesis blocks: one hidden ReLU layer (section 4.1.1); Adam and the Huber loss (BDQN's own);
# learning starts once one batch is collected (section 4.2); one gradient step per environment step
# (Algorithm 2, lines 8-10; the Pendulum block takes two, chosen by docs/learning_quality.md);
# eps = eps_fin + (1 - eps_fin) exp(-decay * steps) (Table 4.1).
# Evaluation: `sb3-bdqn train` evaluates Lunar Lander for at most 500 steps (section 4.2.4) and Mountain Car for
# at most 1000 (its training episodes have no time limit) unless --eval-env-kwargs is given; see docs/zoo.md.

# Thesis Swing-Up Pendulum (section 4.1.2): 30 iterations of C = 200 (section 4.2.1, Fig. 4.3)
sb3_bdqn/PendulumSwingUp-v0:
  n_timesteps: 6000                  # 30 iterations x C = 200 (section 4.2.1)
  policy: 'MlpPolicy'                # fully connected Q-network, one output per action (section 4.1.1)
  policy_kwargs: "dict(net_arch=[20], residual_init='zero_output')"  # one hidden layer (section 4.1.1); Fig. 4.3 spans 2-20 neurons; zero output layer: docs/learning_quality.md
  env_wrapper:
    - sb3_bdqn.envs.ScaleReward:       # r / 10 while training only; Monitor (inside) records unscaled returns
        scale: 0.1
  batch_size: 128                    # Table 4.1
  buffer_size: 100000                # Table 4.1
  gamma: 0.95                        # Table 4.1
  learning_rate: 0.003               # Table 4.1
  learning_starts: 128               # learning starts once one batch is collected (section 4.2)
  train_freq: 1                      # one update per environment step (Algorithm 2, line 8)
  gradient_steps: 2                  # two gradient steps per environment step: the biggest lever of docs/learning_quality.md
                                     # (twice Algorithm 2's compute; DQN at equal compute: -params gradient_steps:2)
  max_grad_norm: null                # no clipping (the thesis names none; at 10 it never fired here)
  target_update_interval: 200        # C (section 4.2.1)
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
  train_freq: 1                      # one update per environment step (Algorithm 2, line 8)
  gradient_steps: 1                  # one gradient step per update
  target_update_interval: 500        # C: Fig. 4.6 compares several C that the text does not list; our choice
  exploration_schedule_type: 'exponential'  # Table 4.1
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
  train_freq: 1                      # one update per environment step (Algorithm 2, line 8)
  gradient_steps: 1                  # one gradient step per update
  target_update_interval: 10000      # C (section 4.2.4: "set much slower to C = 10.000 for BDQN")
  exploration_schedule_type: 'exponential'  # Table 4.1
  exploration_initial_eps: 1.0       # Table 4.1
  exploration_final_eps: 0.01        # Table 4.1
  exploration_decay: 0.00006         # Table 4.1

# RL Zoo's classic suite: RL Zoo's DQN block (its dqn.yml, rl_zoo3 2.9.2) with the same environment steps, and three
# changes that docs/benchmark.md explains: residuals of one hidden layer of 256 (RL Zoo's DQN: two), enough merges
# (K merges are a K-step lookahead: about 100 to 400 here) and the gradient steps a residual needs to fit before its
# merge (2 to 4 per environment step). Chosen on seed 100; docs/benchmark.md reports seeds 0-4.
CartPole-v1:
  n_timesteps: !!float 5e4
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[256], layer_norm=True)"  # without LayerNorm: 298.3 on seeds 100-102 against 500.0 (research/studies/corrective_boosting.yml)
  learning_rate: !!float 2.3e-3
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  gamma: 0.99
  train_freq: 256
  gradient_steps: 512                # 2 per environment step (RL Zoo's DQN: 128, i.e. 0.5); 128 per residual gave 154 on seed 100
  target_update_interval: 256        # C: one merge per rollout, 195 members in 5e4 steps (C = 1024, 48 members: 132 on seed 100)
  exploration_fraction: 0.16
  exploration_final_eps: 0.04

Acrobot-v1:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  # zero_output: -352.8, default: -497.0 on seed 100; layer_norm level with none on seeds 100-102 (-79.3 against -79.8),
  # kept as the one setting of three blocks (research/studies/corrective_boosting.yml)
  policy_kwargs: "dict(net_arch=[256], residual_init='warm_start', layer_norm=True)"
  learning_rate: !!float 6.3e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  train_freq: 4
  gradient_steps: 16                 # 4 per environment step (RL Zoo's DQN: -1, i.e. 1)
  target_update_interval: 250        # C: RL Zoo's DQN target update interval, 400 members in 1e5 steps
  exploration_fraction: 0.12
  exploration_final_eps: 0.1

MountainCar-v0:
  n_timesteps: !!float 1.2e5
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[256])"  # zero output layer (the default); 'default' init: -200.0 on seed 100
  learning_rate: !!float 4e-3
  batch_size: 128
  buffer_size: 10000
  learning_starts: 1000
  gamma: 0.98
  train_freq: 16
  gradient_steps: 32                 # 2 per env step: -130.2 on seed 100 (RL Zoo's DQN: 0.5, -180.9; 4: -200.0)
  target_update_interval: 600        # C: RL Zoo's DQN target update interval, 200 members in 1.2e5 steps
  exploration_fraction: 0.2
  exploration_final_eps: 0.07

LunarLander-v3:
  n_timesteps: !!float 1e5
  policy: 'MlpPolicy'
  # zero output layer (the default); warm_start: 64.5 (C = 250) on seed 100; layer_norm: 151.4 on seeds 100-102
  # against 110.6 without (research/studies/corrective_boosting.yml)
  policy_kwargs: "dict(net_arch=[256], layer_norm=True)"
  learning_rate: !!float 6.3e-4
  batch_size: 128
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  train_freq: 4
  gradient_steps: 16                 # 4 per env step (RL Zoo's DQN: -1, i.e. 1; at C = 250 and 1: 55.3 on seed 100)
  target_update_interval: 1000       # C: 100 members in 1e5 steps, each fitted with 4000 gradient steps (193.3 on seed 100)
  exploration_fraction: 0.12
  exploration_final_eps: 0.1

# Image observations (CnnPolicy: every member has its own features extractor, docs/modules/bdqn.md). Starting
# points, not tuned; docs/results_images.md compares the MinAtar block with dqn_baseline.yml's.
# MinAtar Breakout (pip install 'sb3-bdqn[atari]'): 10 x 10 images, MinAtar's network (Young and Tian 2019:
# one 3 x 3 convolution with 16 filters, 128 units), its replay and exploration values scaled to a 1e5-step run.
# C = 2000: 50 members in a full run; warm_start: each new residual starts from the merged one's extractor
sb3_bdqn/MinAtar-Breakout-v1:
  n_timesteps: !!float 1e5
  policy: 'CnnPolicy'
  policy_kwargs: "dict(features_extractor_class=__import__('sb3_bdqn').MinAtarCNN, net_arch=[], residual_init='warm_start')"
  learning_rate: !!float 2.5e-4
  batch_size: 32
  buffer_size: 100000
  learning_starts: 5000
  gamma: 0.99
  train_freq: 4
  gradient_steps: 1
  target_update_interval: 2000
  exploration_fraction: 0.25
  exploration_final_eps: 0.05

# Atari Pong with SB3's Atari wrappers and 4 stacked frames, as RL Zoo's DQN `atari` block (NatureCNN per member);
# C = 10000 keeps the ensemble at 100 members in 1e6 steps (acting cost grows with members: docs/benchmarks.md)
PongNoFrameskip-v4:
  env_wrapper:
    - stable_baselines3.common.atari_wrappers.AtariWrapper
  frame_stack: 4
  n_timesteps: !!float 1e6
  policy: 'CnnPolicy'
  policy_kwargs: "dict(net_arch=[], residual_init='warm_start')"
  buffer_size: 100000
  learning_rate: !!float 1e-4
  batch_size: 32
  learning_starts: 100000
  target_update_interval: 10000
  train_freq: 4
  gradient_steps: 1
  exploration_fraction: 0.1
  exploration_final_eps: 0.01
