# Thesis Figs. 4.4 and 4.5 (section 4.2.2): the greedy score over C x iterations at 10 hidden neurons (heat-maps per
# compute-matched pair), and the score after the last iteration over hidden neurons per C.
# Run: python -m research update-rate (in parts: --only C=50 --publish docs).
name: update-rate
figure: "4.4, 4.5"
title: "Pendulum: score over C x iterations (10 hidden) and the score after 30 iterations vs hidden neurons per C"
code: research.studies.thesis
build: _build_update_rate
report: _report_update_rate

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
    C: [50, 100, 200, 400, 800]
    heatmap_hidden: 10          # Fig. 4.4's hidden neurons
    hidden: [2, 4, 6, 10, 15, 20]   # Fig. 4.5's
    caption: 10 hidden
  smoke:
    iterations: 3
    C: [25, 50]
    heatmap_hidden: 4
    hidden: [2]
    caption: 4 hidden

publish:
  page: results.md
  out: thesis
  files:
    results_update_rate_*.png: images/
    data.csv: data/update-rate.csv
    summary.json: data/update-rate.json
  replaces: [images/results_update_rate_heatmaps.png]
data_columns: [hidden, C, gradient_steps, seed, iteration, score]
in_parts: true

# The thesis' claims (section 4.2.2) that the results page gives a verdict on (research/report/thesis_sections.py):
# the claim, in the page's words ({...}: filled in from the data; stated per pair of arms of equal gradient steps),
# the side the thesis puts BDQN on (expect: ahead, behind or level) and the thesis' numbers
claims:
  rather_similar:
    claim: 'At {size} neurons the two are "rather similar" for C above {above} ({pair})'
    expect: level
    values: {above: 200}
  improved_at_every_C:
    claim: "BDQN improved upon DQN at every C, especially with less complex models ({pair})"
    expect: ahead
  fewer_neurons:
    claim: "With slower updates both need fewer neurons to reach scores up to {score}"
    values: {score: -100}
  stable_policies:
    claim: "Except for C = 50 both algorithms learned stable policies given enough hidden neurons"
    why: "the thesis gives no threshold for a stable policy: no verdict"
