# Thesis Fig. 4.7 (section 4.2.4): Lunar Lander, the greedy score after each of 250 training episodes (5-episode
# moving average), three model sizes, per arm of the comparison of BDQN with DQN. Run: python -m research lunar-lander.
name: lunar-lander
figure: "4.7"
title: "Lunar Lander: greedy score after each of 250 training episodes, three model sizes, 5-episode average"
code: research.studies.thesis
build: _build_lunar_lander
report: _report_lunar_lander

# The RL Zoo blocks every run starts from (the arms' overrides and the grid's hidden neurons and C on top; C from the blocks: 600 for DQN, 10,000 for BDQN, section 4.2.4)
blocks:
  bdqn: {file: hyperparams/bdqn.yml, keys: [sb3_bdqn/LunarLanderThesis-v0]}
  dqn_baseline: {file: hyperparams/dqn_baseline.yml, keys: [sb3_bdqn/LunarLanderThesis-v0]}

# The arms of the comparison (research/harness/arms.py adds dqn_gs<n>: DQN at a BDQN arm's gradient steps per
# environment step where they differ from the DQN block's)
arms:
  bdqn_alg2:
    algo: bdqn
    why: "Algorithm 2 as written (thesis chapter 3) and run (section 4.1.1: Adam, the Huber loss, no clipping)"
    overrides:
      policy_kwargs: {residual_init: default, reset_optimizer: true, shrinkage: 1.0}
      max_grad_norm: null
      loss: huber
      gradient_steps: 1
  bdqn: {algo: bdqn, why: "BDQN with the project's defaults (the bdqn.yml block as it is)"}
  dqn: {algo: dqn_baseline, why: "DQN as the thesis ran it (the dqn_baseline.yml block, Algorithm 1: one gradient step)"}

seeds:
  chosen: [{from: learning-quality}]   # on the Pendulum: no run here is on its environment
  report: {full: [0, 1], smoke: [0]}

protocol:
  evaluation: "after every finished training episode the greedy policy over the profile's eval_episodes episodes of at most 500 steps"
  eval_env_id: sb3_bdqn/LunarLanderThesisEval-v0

profiles:
  full:
    episodes: 250
    hidden: [25, 50, 100]
    eval_episodes: 1
  smoke:
    episodes: 3
    hidden: [4]
    eval_episodes: 1
    env_kwargs: {max_episode_steps: 30}
    overrides: {learning_starts: 16, batch_size: 16, target_update_interval: 40}

publish:
  page: results.md
  out: thesis
  files:
    results_lunar_lander.png: images/
    data.csv: data/lunar-lander.csv
    summary.json: data/lunar-lander.json
data_columns: [hidden, C, gradient_steps, seed, episode, steps, episode_length, episode_return, score]
in_parts: true

# The thesis' claims (section 4.2.4) that the results page gives a verdict on (research/report/thesis_sections.py):
# the claim, in the page's words ({...}: filled in from the data), the arms it compares and the thesis' numbers with
# the bounds the verdict takes for "about" (values)
claims:
  dqn_collects_200:
    claim: "DQN with the largest model ({hidden} hidden) eventually collects about {score} points"
    compares: [dqn]
    values: {score: 200, at_least: 180}
  bdqn_never_positive:
    claim: "BDQN never achieves positive scores consistently ({arm}, {hidden} hidden)"
    values: {consistently: 0.5}
  hovering:
    claim: "Both algorithms reach a score of about {score} (hovering) reasonably fast"
    values: {score: -60, low: -100, high: -20}
