# Thesis Fig. 4.6 (section 4.2.3): Mountain Car without a time limit, the steps of each training episode over the
# first 50 finished episodes, per arm of the comparison of BDQN with DQN. Run: python -m research sparse-rewards.
name: sparse-rewards
figure: "4.6"
title: "Mountain Car: steps per training episode over 50 finished episodes, 10 and 50 hidden neurons, two C"
code: research.studies.thesis
build: _build_sparse_rewards
report: _report_sparse_rewards

# The RL Zoo blocks every run starts from (the arms' overrides and the grid's hidden neurons and C on top)
blocks:
  bdqn: {file: hyperparams/bdqn.yml, keys: [sb3_bdqn/MountainCarThesis-v0]}
  dqn_baseline: {file: hyperparams/dqn_baseline.yml, keys: [sb3_bdqn/MountainCarThesis-v0]}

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
  report: {full: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], smoke: [0, 1]}

protocol:
  evaluation: "none (thesis: \"without any evaluation policy\"): the steps of each finished training episode"
  eval_episodes: 0
  smoke_overrides: {learning_starts: 16, batch_size: 16}

profiles:
  full:
    episodes: 50                # train until 50 episodes are finished
    hidden: [10, 50]
    C: [500, 1000]
    late_after: 20              # the headline's median steps per episode after this episode
  smoke:
    episodes: 3
    hidden: [4]
    C: [25, 50]
    late_after: 1
    env_kwargs: {max_episode_steps: 40}

publish:
  page: results.md
  out: thesis
  files:
    results_sparse_rewards.png: images/
    data.csv: data/sparse-rewards.csv
    summary.json: data/sparse-rewards.json
  replaces: [data/results_sparse_rewards.csv]
data_columns: [hidden, C, gradient_steps, seed, episode, steps, episode_length]
in_parts: true

# The thesis' claims (section 4.2.3) that the results page gives a verdict on (research/report/thesis_sections.py):
# the claim, in the page's words ({...}: filled in from the data; stated per arm, or per BDQN arm against dqn), the
# side the thesis puts it on (expect: ahead, behind or level; of the steps, fewer is better) and the thesis' numbers
claims:
  first_episode:
    claim: "Every agent took around {steps:,} steps to finish its first episode"
    values: {steps: 10000}
  fewer_steps:
    claim: "With {hidden} hidden neurons BDQN required fewer steps overall than DQN ({arm})"
    expect: behind
  slower_is_better:
    claim: "With the slower update rate both did better (fewer steps) with less variance ({arm})"
    expect: behind
  solved:
    claim: "With {hidden} hidden neurons both solve the task in about {low}-{high} steps after episode 20 ({arm})"
    values: {low: 300, high: 500}
  overfits:
    claim: 'In the last episodes BDQN "slightly overfits": more steps again ({arm})'
    expect: ahead
