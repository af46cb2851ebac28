# BDQN on Lunar Lander beyond the thesis (docs/beyond_the_thesis.md): why the thesis' BDQN failed, and a configuration
# that lands. The configurations (arms) run in five parts (profiles.full.runs): the thesis' settings on seed 0
# (150,000 steps), the first search and the second search on the search seed, the reported configurations on the
# reporting seeds 0-4 (500,000 steps each), and the chosen BDQN with both DQNs on the held-out seeds 5-9.
# Run: python -m research lunar-lander-search (a subset: --only variant=... seed=...).
name: lunar-lander-search
figure: ""
title: "Lunar Lander beyond the thesis: its BDQN's failure, two searches on seed 100, the chosen BDQN and DQN on seeds 0-9"
code: research.studies.lunar_lander_search
build: _build
report: _report
settings: _settings

# The LunarLander-v3 block has had layer_norm=True since 2026-12-24 (the corrective study's choice), so the BDQN
# arms below resolve to it now; the published runs of this study were made before, without it (each run's data
# record its settings, and a run whose settings changed is run again, not reused).
blocks:
  bdqn: {file: hyperparams/bdqn.yml, keys: [sb3_bdqn/LunarLanderThesis-v0, LunarLander-v3]}
  dqn_baseline: {file: hyperparams/dqn_baseline.yml, keys: [LunarLander-v3]}

# Shared by the goal runs (LunarLander-v3, 1000-step training episodes, protocol.n_envs environments stepped together:
# C and the step budget count environment steps of all of them): RL Zoo's DQN values for Lunar Lander (lr 6.3e-4,
# batch 128, 50k buffer, gamma 0.99, linear exploration to 0.1 over 12%), one hidden layer of 256, 2 gradient steps
# per 4 environment steps (RL Zoo: 4). The arms below merge them (<<: *goal) and change what they name.
shared:
  goal: &goal
    learning_rate: 6.3e-4
    batch_size: 128
    buffer_size: 50000
    learning_starts: 1000
    gamma: 0.99
    train_freq: 1
    gradient_steps: 2
    exploration_schedule_type: linear
    exploration_fraction: 0.12
    exploration_final_eps: 0.1
    policy_kwargs: {net_arch: [256]}

# The configurations: algorithm, the environment of their Zoo block and of training, overrides of the block
arms:
  thesis_bdqn:
    algo: bdqn
    env_id: sb3_bdqn/LunarLanderThesis-v0
    why: "the thesis' failure, on the thesis' environment (2000-step training episodes): Algorithm 2 as the thesis ran it (section 4.2.4, Table 4.1, the thesis block): a default-initialised residual of 50 neurons, a fresh Adam every merge, no clipping, C = 10000"
    overrides: {policy_kwargs: {residual_init: default, reset_optimizer: true, shrinkage: 1.0}, max_grad_norm: null}
  dqn:
    algo: dqn_baseline
    env_id: LunarLander-v3
    why: "this package's DQN (SB3's DQN with the thesis' options) with RL Zoo's target update interval for Lunar Lander"
    overrides: {<<: *goal, target_update_interval: 250}
  bdqn_c2500:
    algo: bdqn
    env_id: LunarLander-v3
    overrides: {<<: *goal, target_update_interval: 2500}
  bdqn_c2500_n3:
    algo: bdqn
    env_id: LunarLander-v3
    why: "3-step Bellman residuals: each merge backs values up 3 steps instead of 1"
    overrides: {<<: *goal, target_update_interval: 2500, n_steps: 3}
  bdqn_c250_geo:
    algo: bdqn
    env_id: LunarLander-v3
    why: "as many merges as DQN's target updates (C = 250: 2000 merges), residuals shrinking from 256 to 16 neurons"
    overrides: {<<: *goal, target_update_interval: 250, residual_schedule: {type: geometric, factor: 0.99, min: 16}}
  bdqn_c1250:
    algo: bdqn
    env_id: LunarLander-v3
    why: "twice the merges of bdqn_c2500 (C = 1250: 400 members of 256): the horizon limit of the thesis' failure"
    overrides: {<<: *goal, target_update_interval: 1250}
  bdqn_c2500_lin:
    algo: bdqn
    env_id: LunarLander-v3
    why: "bdqn_c2500 with the learning rate decayed linearly to 0 over training: later residuals, fitting ever smaller corrections, take ever smaller Adam steps (Adam's step does not shrink with the loss)"
    overrides: {<<: *goal, target_update_interval: 2500, learning_rate: lin_6.3e-4}
  bdqn_c2500_g4:
    algo: bdqn
    env_id: LunarLander-v3
    why: "twice the gradient steps per residual (2500 instead of 1250: 4 per 4 environment steps, RL Zoo's value)"
    overrides: {<<: *goal, target_update_interval: 2500, gradient_steps: 4}
  bdqn_c2500_g4_warm:
    algo: bdqn
    env_id: LunarLander-v3
    why: "each residual starts from the hidden layers of the one just merged (its features), output layer zero"
    overrides: {<<: *goal, policy_kwargs: {net_arch: [256], residual_init: warm_start}, target_update_interval: 2500, gradient_steps: 4}
  bdqn_c2500_g8:
    algo: bdqn
    env_id: LunarLander-v3
    why: "four times the gradient steps per residual of bdqn_c2500 (5000: 8 per 4 environment steps)"
    overrides: {<<: *goal, target_update_interval: 2500, gradient_steps: 8}
  bdqn_c2500_g16:
    algo: bdqn
    env_id: LunarLander-v3
    why: "the underfitting finding pushed one step further: 16 gradient steps per 4 environment steps (10,000 per residual), run on the search seed and, chosen beforehand, on the reporting seeds (hyperparams/bdqn.yml's LunarLander-v3 block until that became the classic suite's 1e5-step block)"
    overrides: {<<: *goal, target_update_interval: 2500, gradient_steps: 16}
  dqn_g4:
    algo: dqn_baseline
    env_id: LunarLander-v3
    why: "the DQN baseline of the reporting seeds: RL Zoo's gradient steps for DQN on Lunar Lander (1 per environment step), the other values as every run here"
    overrides: {<<: *goal, target_update_interval: 250, gradient_steps: 4}
  dqn_g16:
    algo: dqn_baseline
    env_id: LunarLander-v3
    why: "DQN at bdqn_c2500_g16's gradient steps (16 per 4 environment steps): the compute-matched baseline"
    overrides: {<<: *goal, target_update_interval: 250, gradient_steps: 16}
  bdqn_c2500_tanh:
    algo: bdqn
    env_id: LunarLander-v3
    why: "tanh members: a ReLU member extrapolates linearly away from the states it was fitted on, and 200 of them add up their extrapolations where the policy goes next; a tanh member's output stays bounded there"
    overrides: {<<: *goal, policy_kwargs: {net_arch: [256], activation_fn: torch.nn.Tanh}, target_update_interval: 2500}
  bdqn_c1000_geo:
    algo: bdqn
    env_id: LunarLander-v3
    why: "more, smaller members: C = 1000 with residuals shrinking from 256 to 32 neurons (factor 0.99 per merge)"
    overrides: {<<: *goal, target_update_interval: 1000, residual_schedule: {type: geometric, factor: 0.99, min: 32}}

seeds:
  search: [100]                   # the seed the configurations were chosen on
  report: {full: [0, 1, 2, 3, 4], smoke: [0, 1]}
  held_out: [5, 6, 7, 8, 9]       # seeds that chose nothing: the chosen BDQN and both DQNs are reported on them as well
  chosen:
    - chose: "bdqn_c2500_g16, chosen on the search seed and, after bdqn_c2500_g8 fell short on the reporting seeds 0-4, on those"
      study: lunar-lander-search
      env_id: LunarLander-v3
      seeds: [100, 0, 1, 2, 3, 4]
      why: "bdqn_c2500_g16 was run on the reporting seeds after bdqn_c2500_g8 had fallen short there, so they served its choice too; only the held-out seeds chose nothing"

protocol:
  evaluation: "greedy evaluation every eval_every environment steps over 5 episodes of at most 500 steps (thesis section 4.2.4), each evaluation episode from its own seeded environment (seed + 10000 + i), unscaled return"
  final_evaluation: "the final model over each of final_eval_episodes new episodes of at most 500 steps (the first entry's environments seeded seed + 20000 + i, so the longer evaluation extends the shorter)"
  eval_episodes: 5
  eval_max_steps: 500             # steps of an evaluation episode of LunarLander-v3 (the thesis' runs: its 500-step evaluation environment)
  thesis_eval_env_id: sb3_bdqn/LunarLanderThesisEval-v0
  n_envs: 4                       # training environments of the goal runs, stepped together (the thesis run: one)
  threads: one torch thread per run
  contribution_parts: [thesis, first search, search]   # the parts whose runs get the contribution analysis

# A run: [part, configuration, seeds, environment steps]; seeds: a list, "search" or "held_out" (the seeds above), or
# "report" (the profile's reporting seeds)
profiles:
  full:
    runs:
      - [thesis, thesis_bdqn, [0], 150000]
      - [first search, bdqn_c2500, [0, 1], 500000]
      - [first search, bdqn_c2500_n3, search, 500000]
      - [first search, bdqn_c1000_geo, [0], 500000]
      - [first search, bdqn_c250_geo, search, 500000]
      - [first search, dqn, [0], 500000]
      # the second search on the search seed, one change at a time against bdqn_c2500
      - [search, bdqn_c2500, search, 500000]
      - [search, bdqn_c1250, search, 500000]
      - [search, bdqn_c2500_lin, search, 500000]
      - [search, bdqn_c2500_tanh, search, 500000]
      - [search, bdqn_c2500_g4, search, 500000]
      - [search, bdqn_c2500_g4_warm, search, 500000]
      - [search, bdqn_c2500_g8, search, 500000]
      - [search, bdqn_c2500_g16, search, 500000]
      # the chosen BDQN (first), the earlier choice bdqn_c2500_g8, this package's DQN with the same values and RL
      # Zoo's gradient steps, and the same DQN at the chosen BDQN's gradient steps
      - [reporting, bdqn_c2500_g16, report, 500000]
      - [reporting, bdqn_c2500_g8, report, 500000]
      - [reporting, dqn_g4, report, 500000]
      - [reporting, dqn_g16, report, 500000]
      - [held-out, bdqn_c2500_g16, held_out, 500000]
      - [held-out, dqn_g4, held_out, 500000]
      - [held-out, dqn_g16, held_out, 500000]
    eval_every: 10000
    final_eval_episodes: [20, 100]
    heuristic_episodes: 30
  smoke:
    runs:
      - [thesis, thesis_bdqn, [0], 800]
      - [search, bdqn_c1000_geo, search, 2000]
      - [reporting, bdqn_c2500_g16, report, 800]
      - [reporting, dqn_g4, report, 800]
      - [held-out, bdqn_c2500_g16, [5], 800]
    eval_every: 400
    final_eval_episodes: [2, 4]
    heuristic_episodes: 3
    overrides: {learning_starts: 200, batch_size: 32, gradient_steps: 1}
    env_kwargs: {max_episode_steps: 100}
    eval_env_kwargs: {max_episode_steps: 50}

publish:
  page: beyond_the_thesis.md
  out: lunar
  files:
    beyond_lunar_lander_held_out.png: images/
    beyond_thesis_failure.png: images/
    beyond_lunar_search.png: images/
    beyond_lunar_lander.png: images/
    beyond_contributions_thesis_bdqn_s0.png: images/
    beyond_contributions_bdqn_c2500_s100.png: images/
    beyond_contributions_bdqn_c2500_g16_s100.png: images/
  # each run's own files: the page's data, published also for a subset of the runs (runs made at different times add
  # up in the documentation's folder)
  runs:
    per_run/*: data/lunar_lander_search/
data_columns: []

# How the settings came about, in order (the page tells each step's numbers)
history:
  - step: thesis
    runs: [thesis_bdqn]
    why: "the thesis' settings on the thesis' environment: the failure that the page explains"
  - step: first search
    runs: [bdqn_c2500, bdqn_c2500_n3, bdqn_c1000_geo, bdqn_c250_geo, dqn]
    why: "followed the horizon finding of the thesis' failure: many more merges, gamma 0.99, RL Zoo's DQN values (shared.goal); BDQN landed but stayed below DQN"
  - step: second search
    runs: [bdqn_c2500, bdqn_c1250, bdqn_c2500_lin, bdqn_c2500_tanh, bdqn_c2500_g4, bdqn_c2500_g4_warm, bdqn_c2500_g8, bdqn_c2500_g16]
    why: "why BDQN stayed below DQN: one change at a time against bdqn_c2500 on the search seed"
  - step: reporting
    runs: [bdqn_c2500_g16, bdqn_c2500_g8, dqn_g4, dqn_g16]
    why: "bdqn_c2500_g8 was run on the reporting seeds first and fell short there; bdqn_c2500_g16 was then run on them, so they served its choice too (seeds.chosen)"
  - step: held-out
    runs: [bdqn_c2500_g16, dqn_g4, dqn_g16]
    why: "the chosen BDQN and both DQNs on seeds 5-9, which chose nothing"
