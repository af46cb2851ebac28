# Thesis Fig. 4.10 (section 4.2.7): BDQN with prioritized against uniform replay, batch 16 and 32.
# Run: python -m research per.
name: per
figure: "4.10"
title: "Pendulum: BDQN with prioritized vs uniform replay, batch 16 and 32, eps = 0.01, alpha = 0.3, 15 hidden"
code: research.studies.thesis
build: _build_per
report: _report_per

# The RL Zoo blocks every run starts from (the arms' overrides and the grid's hidden neurons and C on top; learning starts once one batch is collected, thesis section 4.2)
blocks:
  bdqn: {file: hyperparams/bdqn.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}

arms:
  uniform: {algo: bdqn}
  prioritized:
    algo: bdqn
    why: "prioritized replay of thesis section 4.2.7 (eps = 0.01, alpha = 0.3)"
    overrides:
      replay_buffer_class: sb3_bdqn.PrioritizedReplayBuffer
      replay_buffer_kwargs: {alpha: 0.3, eps: 0.01}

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
    batch: [16, 32]
    C: [100, 200]
    late: [20, 30]
  smoke:
    iterations: 3
    hidden: 4
    batch: [8, 16]
    C: [25, 50]
    late: [2, 3]

publish:
  page: results.md
  out: thesis
  files:
    results_per.png: images/
    data.csv: data/per.csv
    summary.json: data/per.json
  replaces: [data/results_per.csv]
data_columns: [hidden, batch, C, seed, iteration, score]

# The thesis' claims (section 4.2.7) that the results page gives a verdict on (research/report/thesis_sections.py):
# the claim ({...}: filled in from the data: the largest and smallest C and batch), the arms it compares and the side
# the thesis puts prioritized replay on (expect: ahead, behind or level)
claims:
  no_improvement:
    claim: "With C = {slow} and batch {big} prioritized replay did not improve the results"
    compares: [prioritized, uniform]
    expect: level
  less_variance:
    claim: "With C = {slow} and batch {big} prioritized replay gave less variance in the last iterations"
    compares: [prioritized, uniform]
    expect: behind
  improved_slightly:
    claim: "With batch {small} and the faster C = {fast} it improved learning slightly"
    compares: [prioritized, uniform]
    expect: ahead
