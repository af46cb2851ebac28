# Thesis Fig. 4.9 (section 4.2.6): max_a Q(s, a) over (angle, velocity) for DQN, BDQN and Double BDQN.
# Run: python -m research value-function.
name: value-function
figure: "4.9"
title: "Pendulum: max_a Q over (angle, velocity) for DQN, BDQN and Double BDQN, 15 hidden, C = 400"
code: research.studies.thesis
build: _build_value_function
report: _report_value_function

# The RL Zoo blocks every run starts from (the arms' overrides and the grid's hidden neurons and C on top)
blocks:
  bdqn: {file: hyperparams/bdqn.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}
  dqn_baseline: {file: hyperparams/dqn_baseline.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}

arms:
  DQN: {algo: dqn_baseline}
  BDQN: {algo: bdqn}
  Double BDQN: {algo: bdqn, overrides: {double_q: true}}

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
    hidden: 15
    C: 400
    shown_iterations: [1, 5, 10, 20, 30]
  smoke:
    iterations: 3
    hidden: 4
    C: 50
    shown_iterations: [1, 3]

publish:
  page: results.md
  out: thesis
  files:
    results_value_function.png: images/
    data.csv: data/value-function.csv
    summary.json: data/value-function.json
  replaces: [data/results_value_function.csv]
data_columns: [hidden, C, gradient_steps, seed, iteration, score, q_max, q_min]

# The thesis' claims (section 4.2.6) that the results page gives a verdict on (research/report/thesis_sections.py):
# the claim ({...}: filled in from the data), the arms it is stated for, the side of 0 the thesis puts their largest
# value on (expect) and the thesis' numbers
claims:
  overestimates:
    claim: "{arm} overestimates (values up to {size} where every true value is at most 0)"
    compares: [DQN, BDQN]
    expect: ahead
    values: {size: 6}
  only_double_below_zero:
    claim: "Only Double BDQN stays below 0 with all its values"
    compares: [Double BDQN]
