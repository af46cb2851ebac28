# The learning-quality study on the thesis' Swing-Up Pendulum (docs/learning_quality.md): which design of BDQN's
# residual makes it at least as good as DQN with fewer hidden neurons (thesis section 4.2.1).
# Part 1 (ablation): the BDQN variants at the profile's ablation_hidden, DQN at its dqn_hidden and dqn_gs2 at
# ablation_hidden. Part 2 (the follow-up, thesis Fig. 4.3's grid): the best variant by choose_best (the highest mean,
# over ablation_hidden, of the late-window mean), DQN, and DQN with the best variant's gradient steps, at grid_hidden.
# Run: python -m research learning-quality.
name: learning-quality
figure: ""
title: "Pendulum: BDQN's residual designs against DQN at 10 and 20 hidden, then the best one's Fig. 4.3 grid against DQN"
code: research.studies.learning_quality
build: ablation_specs
report: _report
follow_up: _grid_after_ablation

blocks:
  bdqn: {file: hyperparams/bdqn.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}
  dqn_baseline: {file: hyperparams/dqn_baseline.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}

# The variants (label -> overrides of the block): every BDQN variant states all studied options, whatever the defaults
arms:
  literal:
    algo: bdqn
    why: "Algorithm 2 as written: a default-initialised residual, a fresh Adam, SB3's clipping at norm 10, Huber, 1 step"
    overrides: {policy_kwargs: {residual_init: default, reset_optimizer: true, shrinkage: 1.0}, max_grad_norm: 10, loss: huber, gradient_steps: 1}
  literal_gs2:
    algo: bdqn
    overrides: {policy_kwargs: {residual_init: default, reset_optimizer: true, shrinkage: 1.0}, max_grad_norm: 10, loss: huber, gradient_steps: 2}
  zero_output:
    algo: bdqn
    overrides: {policy_kwargs: {residual_init: zero_output, reset_optimizer: true, shrinkage: 1.0}, max_grad_norm: 10, loss: huber, gradient_steps: 1}
  zero_output_noclip:
    algo: bdqn
    overrides: {policy_kwargs: {residual_init: zero_output, reset_optimizer: true, shrinkage: 1.0}, max_grad_norm: null, loss: huber, gradient_steps: 1}
  zero_output_keep_adam:
    algo: bdqn
    overrides: {policy_kwargs: {residual_init: zero_output, reset_optimizer: false, shrinkage: 1.0}, max_grad_norm: 10, loss: huber, gradient_steps: 1}
  warm_start:
    algo: bdqn
    overrides: {policy_kwargs: {residual_init: warm_start, reset_optimizer: true, shrinkage: 1.0}, max_grad_norm: 10, loss: huber, gradient_steps: 1}
  zero_output_shrink0.5:
    algo: bdqn
    overrides: {policy_kwargs: {residual_init: zero_output, reset_optimizer: true, shrinkage: 0.5}, max_grad_norm: 10, loss: huber, gradient_steps: 1}
  zero_output_mse:
    algo: bdqn
    overrides: {policy_kwargs: {residual_init: zero_output, reset_optimizer: true, shrinkage: 1.0}, max_grad_norm: 10, loss: mse, gradient_steps: 1}
  zero_output_noclip_gs2:
    algo: bdqn
    why: "the best of the ablation: the defaults of BDQN and of the Pendulum block of hyperparams/bdqn.yml"
    overrides: {policy_kwargs: {residual_init: zero_output, reset_optimizer: true, shrinkage: 1.0}, max_grad_norm: null, loss: huber, gradient_steps: 2}
  zero_output_keep_adam_noclip_gs2:
    algo: bdqn
    overrides: {policy_kwargs: {residual_init: zero_output, reset_optimizer: false, shrinkage: 1.0}, max_grad_norm: null, loss: huber, gradient_steps: 2}
  zero_output_mse_noclip:
    algo: bdqn
    why: "round 2, added after round 1 (the variants above) showed the squared loss helping at 20 neurons: is clipping active with the squared loss?"
    overrides: {policy_kwargs: {residual_init: zero_output, reset_optimizer: true, shrinkage: 1.0}, max_grad_norm: null, loss: mse, gradient_steps: 1}
  zero_output_mse_noclip_gs2:
    algo: bdqn
    why: "round 2: does the squared loss add to 2 gradient steps?"
    overrides: {policy_kwargs: {residual_init: zero_output, reset_optimizer: true, shrinkage: 1.0}, max_grad_norm: null, loss: mse, gradient_steps: 2}
  dqn: {algo: dqn_baseline, why: "the DQN baseline", overrides: {gradient_steps: 1}}
  dqn_gs2: {algo: dqn_baseline, why: "DQN with 2 gradient steps per environment step (the compute of the 2-step BDQN variants)", overrides: {gradient_steps: 2}}

seeds:
  search: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
  report: {full: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], smoke: [0]}
  chosen:
    - chose: "BDQN's defaults residual_init='zero_output' and max_grad_norm=None, and the 2 gradient steps per environment step of the Pendulum block of hyperparams/bdqn.yml"
      study: learning-quality
      env_id: sb3_bdqn/PendulumSwingUp-v0
      seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
      why: "the best variant of the ablation, zero_output_noclip_gs2; every figure that reports it reports it on other seeds"
  why: "the study reports the grid of its choice on the seeds it chose on; the thesis' figures report it on seeds 10-19"

protocol:
  evaluation: "after every iteration of C = 200 steps the greedy policy over 5 episodes of 200 steps from random states, unscaled rewards summed, averaged over the episodes; means over seeds with bootstrap 95% intervals"
  criterion: "the highest mean, over ablation_hidden, of the seed mean of each run's mean score over the late window"
  targets: "the best variant's late-window mean at 8 and 10 hidden at least DQN's (1 step, and the best variant's steps), and a final score of -200 or better at 20 hidden; met only where the 95% interval says so"
  # Where the thesis saw BDQN ahead of DQN in Fig. 4.3 (section 4.2.1): the page's grid section compares seed means there
  thesis_region: {hidden: [8, 10], iterations: [9, 15]}
  # The pairs the page compares (docs/learning_quality.md's generated comparisons): a - b of the late-window mean per
  # ablation hidden size, with its 95% interval (each arm's seeds resampled on their own)
  comparisons:
    - {a: zero_output, b: literal, tests: "a zero output layer against PyTorch's initialisation of a new residual (1 step)"}
    - {a: zero_output_noclip_gs2, b: literal_gs2, tests: "the same with 2 gradient steps (and no clipping)"}
    - {a: warm_start, b: zero_output, tests: "the merged residual's hidden layers as the start of the next"}
    - {a: zero_output_keep_adam, b: zero_output, tests: "Adam's state kept across a merge (1 step)"}
    - {a: zero_output_keep_adam_noclip_gs2, b: zero_output_noclip_gs2, tests: "Adam's state kept across a merge (2 steps)"}
    - {a: zero_output_noclip, b: zero_output, tests: "no gradient clipping, Huber loss"}
    - {a: zero_output_mse_noclip, b: zero_output_mse, tests: "no gradient clipping, squared loss"}
    - {a: zero_output_mse, b: zero_output, tests: "the squared loss against Huber (1 step)"}
    - {a: zero_output_mse_noclip_gs2, b: zero_output_noclip_gs2, tests: "the squared loss against Huber (2 steps)"}
    - {a: zero_output_shrink0.5, b: zero_output, tests: "shrinkage 0.5 against 1"}
    - {a: zero_output_noclip_gs2, b: zero_output_noclip, tests: "2 gradient steps per environment step against 1"}
    - {a: dqn_gs2, b: dqn, tests: "the same for DQN"}
    - {a: zero_output, b: dqn, tests: "BDQN against DQN, both 1 step"}
    - {a: zero_output_noclip_gs2, b: dqn_gs2, tests: "BDQN against DQN, both 2 steps (equal gradient steps)"}
    - {a: zero_output_noclip_gs2, b: dqn, tests: "the 2-step BDQN against the thesis' 1-step DQN (twice its gradient steps)"}

profiles:
  full:
    iterations: 30
    late: [20, 30]
    ablation_hidden: [10, 20]
    dqn_hidden: [5, 10, 20]
    grid_hidden: [2, 4, 6, 8, 10, 12, 15, 20]
    variants: [literal, literal_gs2, zero_output, zero_output_noclip, zero_output_keep_adam, warm_start,
               zero_output_shrink0.5, zero_output_mse, zero_output_noclip_gs2, zero_output_keep_adam_noclip_gs2,
               zero_output_mse_noclip, zero_output_mse_noclip_gs2]
  smoke:
    iterations: 3
    late: [2, 3]
    ablation_hidden: [10]
    dqn_hidden: [10]
    grid_hidden: [4, 10]
    variants: [literal, zero_output, zero_output_noclip_gs2]

publish:
  page: learning_quality.md
  out: ablation
  files:
    learning_quality_*.png: images/
    summary.csv: data/learning_quality_summary.csv
    learning_quality_grid.csv: data/
    summary.json: data/learning_quality_study.json
    data.csv: data/learning-quality.csv
data_columns: [hidden, C, gradient_steps, seed, iteration, score, wall_time_s]
