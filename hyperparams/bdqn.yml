# RL Zoo hyperparameters for BDQN (``--algo bdqn``).
# Thesis values: J. E. Tschirner, "Boosted Deep Q-Network", Bachelor thesis, TU Darmstadt, Table 4.1 and section 4.2.

# Thesis Swing-Up Pendulum (section 4.1.2): 30 iterations of C = 200 (section 4.2.1, Fig. 4.3)
sb3_bdqn/PendulumSwingUp-v0:
  n_timesteps: 6000                  # 30 iterations x C = 200 (section 4.2.1)
  policy: 'MlpPolicy'
  policy_kwargs: "dict(net_arch=[20])"  # one hidden layer (section 4.1.1); Fig. 4.3 spans 2-20 neurons
  env_wrapper:
    - sb3_bdqn.envs.ScaleReward:       # r / 10 while training only; Monitor (inside) records unscaled returns
        scale: 0.1
  batch_size: 128                    # Table 4.1
  buffer_size: 100000                # Table 4.1
  gamma: 0.95                        # Table 4.1
  learning_rate: 0.003               # Table 4.1
  learning_starts: 128               # learning starts once one batch is collected (section 4.2)
  train_freq: 1                      # one update per environment step (Algorithm 2, line 8)
  gradient_steps: 1
  target_update_interval: 200        # C (section 4.2.1)
  exploration_schedule: 'exponential'  # Table 4.1: eps = eps_fin + (1 - eps_fin) exp(-decay * steps)
  exploration_initial_eps: 1.0       # Table 4.1
  exploration_final_eps: 0.01        # Table 4.1
  exploration_decay: 0.0005          # Table 4.1
