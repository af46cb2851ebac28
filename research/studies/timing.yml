# Thesis Fig. 4.11 (section 4.2.8): the time between target updates, 200 hidden neurons, C = 1000, on the CPU (and
# the GPU where there is one). Run: python -m research timing.
name: timing
figure: "4.11"
title: "Pendulum: time between target updates over 50 iterations, 200 hidden, C = 1000, CPU (and GPU)"
code: research.studies.thesis
build: _build_timing
report: _report_timing

# The RL Zoo blocks every run starts from (the arms' overrides and the grid's hidden neurons and C on top)
blocks:
  bdqn: {file: hyperparams/bdqn.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}
  dqn_baseline: {file: hyperparams/dqn_baseline.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}

# One gradient step per environment step for every arm, as in the thesis' Algorithms 1 and 2 (the Pendulum block of
# bdqn.yml takes two): equal update counts (protocol.overrides)
arms:
  DQN: {algo: dqn_baseline}
  BDQN, cached targets: {algo: bdqn}
  BDQN, uncached (thesis): {algo: bdqn, overrides: {cache_targets: false}}
  Double BDQN: {algo: bdqn, overrides: {double_q: true}}
  BDQN + PER:
    algo: bdqn
    overrides:
      replay_buffer_class: sb3_bdqn.PrioritizedReplayBuffer
      replay_buffer_kwargs: {alpha: 0.3, eps: 0.01}

seeds:
  report: {full: [0, 1, 2, 3, 4], smoke: [0]}
  why: "what it measures (time) depends on no setting that a study chose on seeds"

protocol:
  evaluation: "none (thesis: \"No evaluation took place during training\"): the wall time of each iteration"
  eval_episodes: 0
  overrides: {gradient_steps: 1}
  devices: "cpu, and cuda where a GPU is available (a profile's devices: ... sets them)"
  smoke_overrides: {learning_starts: 16, batch_size: 16}

profiles:
  full:
    iterations: 50
    hidden: 200
    C: 1000
  smoke:
    iterations: 3
    hidden: 8
    C: 50

publish:
  page: results.md
  out: thesis
  files:
    results_timing.png: images/
    data.csv: data/timing.csv
    summary.json: data/timing.json
  replaces: [data/results_timing.csv]
data_columns: [device, hidden, C, seed, iteration, iteration_time_s]

# The thesis' claims (section 4.2.8) that the results page gives a verdict on, per device
# (research/report/thesis_sections.py): the claim ({...}: filled in), the arms it compares (the first is the one the
# claim is about) and the side the thesis puts it on (expect: ahead, behind or level)
claims:
  bdqn_slower:
    claim: 'BDQN takes much more time than DQN ({device}; DQN "almost twice as fast")'
    compares: ["BDQN, uncached (thesis)", DQN]
    expect: ahead
  bdqn_grows:
    claim: "BDQN's time per iteration keeps growing with every merge ({device})"
    compares: ["BDQN, uncached (thesis)"]
    expect: ahead
  double_slower:
    claim: "Double BDQN needs more time than BDQN ({device})"
    compares: [Double BDQN, "BDQN, cached targets"]
    expect: ahead
  per_slowest_at_start:
    claim: "Prioritized replay is the slowest at the start ({device})"
    compares: [BDQN + PER]
    expect: ahead
  per_grows_slower:
    claim: "Prioritized replay's time per iteration grows more slowly than BDQN's ({device})"
    compares: [BDQN + PER, "BDQN, cached targets"]
    expect: behind
  gpu_speed_up:
    claim: "The GPU speeds BDQN up by almost 7 times"
    why: "shown only with CUDA runs in the data file"
