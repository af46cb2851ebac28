# The corrective study's check on the thesis' Swing-Up Pendulum (docs/modules/bdqn.md, "Corrective boosting"): the
# setting chosen on the classic suite's search seeds, layer_norm=True, against DQN at equal gradient steps, at 10 and 20
# hidden neurons, on seeds no choice was made on, with the thesis' protocol (the greedy score after every iteration).
# Run:    python -m research.studies.corrective_pendulum run --jobs 2 --out runs/corrective-pendulum
# Data:   python -m research.studies.corrective_pendulum collect runs/corrective-pendulum   # -> docs/data/corrective_pendulum.csv
# Page:   python -m research.studies.corrective_pendulum report                             # -> docs/modules/bdqn.md
name: corrective-pendulum
env_id: sb3_bdqn/PendulumSwingUp-v0

# The RL Zoo blocks every run starts from (the arms' overrides and the hidden neurons on top)
blocks:
  bdqn: {file: hyperparams/bdqn.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}
  dqn_baseline: {file: hyperparams/dqn_baseline.yml, keys: [sb3_bdqn/PendulumSwingUp-v0]}

# research/harness/arms.py adds dqn_gs2: DQN at the BDQN block's 2 gradient steps per environment step
arms:
  bdqn_ln:
    algo: bdqn
    why: "the corrective study's choice on the classic suite (search seeds 100-102): layer_norm=True on the Pendulum block"
    overrides: {policy_kwargs: {layer_norm: true}}
  bdqn_ln_n3:
    algo: bdqn
    why: "the simplest drop-in setting reaching the Acrobot-v1 bar on both seed sets of the classic suite: layer_norm=True, n_steps=3"
    overrides: {policy_kwargs: {layer_norm: true}, n_steps: 3}
  bdqn_n3:
    algo: bdqn
    why: "n_steps=3 without LayerNorm, beside bdqn_ln_n3: what of its gain is the n-step returns'"
    overrides: {n_steps: 3}
  bdqn: {algo: bdqn, why: "the Pendulum block alone (hyperparams/bdqn.yml, the project's defaults)"}
  dqn: {algo: dqn_baseline, why: "DQN as the thesis ran it (hyperparams/dqn_baseline.yml: one gradient step)"}
  dqn_gs2_n3:
    algo: dqn_baseline
    why: "DQN at the BDQN block's 2 gradient steps per environment step with n_steps=3, beside bdqn_ln_n3: what n-step returns give DQN"
    overrides: {gradient_steps: 2, n_steps: 3}

hidden: [10, 20]

seeds:
  held_out: [10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
  why: "the Pendulum block was chosen on seeds 0-9 (learning-quality) and layer_norm on the classic suite's search seeds; these chose nothing"

protocol:
  C: 200
  iterations: 30
  # the score of a run: its mean greedy score over iterations 20-30 (the learning-quality study's late window)
  late: [20, 30]

# The comparisons the verdicts are stated for, each a setting against DQN at its gradient steps, per hidden size
compare: [[bdqn_ln, dqn_gs2], [bdqn_ln_n3, dqn_gs2], [bdqn_ln_n3, dqn_gs2_n3], [bdqn_n3, dqn_gs2_n3], [bdqn_ln_n3, bdqn_n3]]
