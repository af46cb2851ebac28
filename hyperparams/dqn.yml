# RL Zoo hyperparameters for SB3's DQN (``--algo dqn``) on the thesis environments, in RL Zoo's format: the DQN
# of the thesis' comparisons. `sb3-bdqn train --algo dqn` reads this file for the env ids below and RL Zoo's own
# dqn.yml for every other id.
# Thesis values: J. E. Tschirner, "Boosted Deep Q-Network", Bachelor thesis, TU Darmstadt, Table 4.1 and section 4.2.
# In all three blocks: one hidden ReLU layer (section 4.1.1), Adam, Huber loss (SB3's DQN); learning starts once
# one batch is collected (section 4.2); one gradient step per environment step (Algorithm 1, lines 9-11);
# tau 1 (a hard copy every C steps, Algorithm 1, line 12; SB3's default).
#
# Exploration: SB3's DQN has only a linear schedule, eps = 1 -> eps_fin over exploration_fraction * n_timesteps
# steps. Table 4.1's eps = eps_fin + (1 - eps_fin) exp(-decay * steps) is approximated by the linear schedule with
# the same number of exploratory steps in expectation (the same area above eps_fin): a ramp of T = 2 / decay steps,
# i.e. exploration_fraction = 2 / (decay * n_timesteps). At T the exponential is still at eps_fin + 0.99 e^-2
# (about 0.14). (A DQN with the exponential schedule itself is the dqn_baseline key, hyperparams/dqn_baseline.yml.)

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
  exploration_initial_eps: 1.0       # Table 4.1
  exploration_final_eps: 0.01        # Table 4.1
  exploration_fraction: 0.6667       # Table 4.1's decay 0.0005: T = 2 / 0.0005 = 4,000 of 6,000 steps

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
  exploration_initial_eps: 1.0       # Table 4.1
  exploration_final_eps: 0.01        # Table 4.1
  exploration_fraction: 0.3333       # Table 4.1's decay 0.00002: T = 2 / 0.00002 = 100,000 of the 300,000-step bound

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
  exploration_initial_eps: 1.0       # Table 4.1
  exploration_final_eps: 0.01        # Table 4.1
  exploration_fraction: 0.2222       # Table 4.1's decay 0.00006: T = 2 / 0.00006 = 33,333 of 150,000 steps
