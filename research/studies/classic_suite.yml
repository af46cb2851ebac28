# RL Zoo's classic suite: BDQN against SB3's DQN at the environment steps of RL Zoo's DQN blocks
# (docs/benchmark.md). Runs: python -m research.harness.classic_suite queue ARMS ENVS --seeds ... (or batch --study ...).
name: classic-suite
envs: [CartPole-v1, Acrobot-v1, MountainCar-v0, LunarLander-v3]

# Where an arm's RL Zoo block comes from
blocks:
  zoo_dqn: RL Zoo's own hyperparams/dqn.yml (rl_zoo3 package)
  bdqn: this package's sb3_bdqn/hyperparams/bdqn.yml

# Each arm: the algorithm, its block, and overrides per env id ("*": every env)
arms:
  dqn:                 # SB3's DQN with RL Zoo's block: the bar
    algo: dqn
    block: zoo_dqn
  bdqn_zoo:            # BDQN with RL Zoo's DQN block, as a user who swaps the class would run it
    algo: bdqn
    block: zoo_dqn
  bdqn:                # BDQN with this package's block for the env id
    algo: bdqn
    block: bdqn
  dqn_gs:              # SB3's DQN with RL Zoo's block at the bdqn arm's gradient steps per environment step
    algo: dqn
    block: zoo_dqn
    overrides:
      CartPole-v1: {gradient_steps: 512}
      Acrobot-v1: {gradient_steps: 16}
      MountainCar-v0: {gradient_steps: 32}
      LunarLander-v3: {gradient_steps: 16}

# The evaluation protocol of every run (one process, one torch thread)
protocol:
  curve_points: 10          # the greedy policy every n_timesteps / 10 steps ...
  curve_episodes: 10        # ... over 10 episodes of a separate environment (seed + curve_seed_offset)
  curve_seed_offset: 10000
  final_episodes: 100       # the score: the final model's greedy return over 100 episodes (seed + final_seed_offset)
  final_seed_offset: 20000

seeds:
  search: [100, 101, 102]   # the searches of docs/benchmark.md chose the bdqn blocks here (classic_suite_search.csv)
  report: [0, 1, 2, 3, 4]   # no choice was made on them
  held_out: [5, 6, 7, 8, 9] # confirm what the reporting seeds show; choose nothing

claims:
  # RL Zoo's bar for BDQN on each environment
  goal: {CartPole-v1: 475.0, Acrobot-v1: -80.0, MountainCar-v0: -110.0, LunarLander-v3: 150.0}
  # RL Zoo's published DQN scores (its benchmark table, one run each; LunarLander: v2): the one of the normalised score
  zoo_dqn_score: {CartPole-v1: 500.0, Acrobot-v1: -76.6, MountainCar-v0: -100.8, LunarLander-v3: 154.4}
  # a uniformly random policy's mean return over the 100 final-evaluation episodes (seeds 20000-20099, actions
  # seeded 0): the zero of the normalised score
  random_score: {CartPole-v1: 23.37, Acrobot-v1: -498.91, MountainCar-v0: -200.0, LunarLander-v3: -183.35}
