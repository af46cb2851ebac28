# Thesis Fig. 4.3 (section 4.2.1): the greedy score over hidden neurons x iterations for each arm of the comparison
# of BDQN with DQN, and the differences of each compute-matched pair. Run: python -m research model-complexity.
name: model-complexity
figure: "4.3"
title: "Pendulum: score over hidden neurons x iterations for Algorithm 2, BDQN and DQN at its gradient steps"
code: research.studies.thesis
build: _build_model_complexity
report: _report_model_complexity

# The RL Zoo blocks every run starts from (the arms' overrides and the grid's hidden neurons and C on top)
blocks:
  bdqn: {file: hyperparams/bdqn.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}
  dqn_baseline: {file: hyperparams/dqn_baseline.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}

# The arms of the comparison (research/harness/arms.py adds dqn_gs<n>: DQN at a BDQN arm's gradient steps per
# environment step where they differ from the DQN block's; on the Pendulum dqn_gs2)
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
  chosen: [{from: learning-quality}]
  report: {full: [10, 11, 12, 13, 14, 15, 16, 17, 18, 19], smoke: [10, 11]}
  why: "the project's defaults were chosen on seeds 0-9; --first-seed 0 runs the seeds of the earlier figures, with their run ids"

protocol:
  evaluation: "after every iteration of C steps the greedy policy over 5 episodes of 200 steps from random states (seeds seed + 10000 + i), unscaled rewards summed, averaged"
  eval_episodes: 5
  eval_seed_offset: 10000
  value_grid: 41                # max_a Q on a 41 x 41 grid of angle and velocity recorded at every evaluation
  smoke_overrides: {learning_starts: 16, batch_size: 16}   # the smoke profile: learning starts after one small batch

profiles:
  full:
    iterations: 30
    hidden: [2, 4, 6, 8, 10, 12, 15, 20]
    C: 200
    window: [8, 10]             # the thesis' window of hidden neurons and iterations, BDQN - DQN with an interval
    window_iterations: [9, 15]
    caption: C = 200
  smoke:
    iterations: 3
    hidden: [2, 4]
    C: 50
    window: [2, 4]
    window_iterations: [2, 3]
    caption: C = 50

publish:
  page: results.md
  out: thesis
  files:
    results_model_complexity_*.png: images/
    data.csv: data/model-complexity.csv
    summary.json: data/model-complexity.json
  replaces: [data/results_model_complexity.csv, images/results_model_complexity.png]
data_columns: [hidden, C, gradient_steps, seed, iteration, score]

# The thesis' claims (section 4.2.1) that the results page gives a verdict on (research/report/thesis_sections.py):
# the claim, in the page's words ({...}: filled in from the data), the arms it compares (BDQN's first), the side the
# thesis puts the first on (expect: ahead, behind or level) and the thesis' numbers it is tested against (values)
claims:
  strongly_outperformed:
    claim: 'BDQN "strongly outperformed" DQN at {low}-{high} neurons and iterations {first}-{last} (Algorithm 2 against DQN, one gradient step each)'
    compares: [bdqn_alg2, dqn]
    expect: ahead
  peak:
    claim: "BDQN peaks at about {peak}"
    compares: [bdqn_alg2]
    values: {peak: -150}
  slightly_higher:
    claim: "DQN peaks \"slightly higher\" than BDQN (slightly: higher by at most {slightly} points, a third of the thesis' {peak}; the thesis gives no number)"
    compares: [dqn, bdqn_alg2]
    expect: ahead
    values: {slightly: 50, peak: -150}
