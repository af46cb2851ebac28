# Thesis Fig. 4.8 (section 4.2.5): BDQN against Double BDQN over C and hidden neurons. Run: python -m research double.
name: double
figure: "4.8"
title: "Pendulum: BDQN vs Double BDQN over C and hidden neurons"
code: research.studies.thesis
build: _build_double
report: _report_double

# The RL Zoo blocks every run starts from (the arms' overrides and the grid's hidden neurons and C on top)
blocks:
  bdqn: {file: hyperparams/bdqn.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}

arms:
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
    hidden: [10, 15]
    C: [200, 400]
    late: [20, 30]              # the late window: Double BDQN - BDQN of the mean score over it
  smoke:
    iterations: 3
    hidden: [4]
    C: [25, 50]
    late: [2, 3]

publish:
  page: results.md
  out: thesis
  files:
    results_double.png: images/
    data.csv: data/double.csv
    summary.json: data/double.json
  replaces: [data/results_double.csv]
data_columns: [hidden, C, gradient_steps, seed, iteration, score]

# The thesis' claim (section 4.2.5) that the results page gives a verdict on (research/report/thesis_sections.py)
claims:
  rather_similar:
    claim: 'BDQN and Double BDQN "performed rather similar" at every C and model size'
    compares: [Double BDQN, BDQN]
    expect: level
