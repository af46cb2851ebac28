# The corrective-boosting options (residual_target, merge_trigger, layer_norm, trainable_members, consolidate_every)
# screened in stages on the classic suite's protocol, arms and blocks (research/studies/classic_suite.yml).
# Each stage expands to its runs (every group: env x arm x seed), run by
#   python -m research.harness.classic_suite batch --study research/studies/corrective_boosting.yml --stage STAGE --jobs 2
# and collected and reported by research/report/corrective_search.py (docs/data/corrective_search.csv, the BDQN page).
# A run's label is STAGE/ARM; an arm here names the classic suite's arm it starts from (`arm`) and its overrides of
# that arm's RL Zoo block (the group's `overrides` first, then the arm's own).
name: corrective-boosting
suite: classic_suite.yml

stages:
  screen_dropin:
    what: every option alone and three combinations, with RL Zoo's DQN block for Acrobot-v1, net_arch=[64] and 30,000 steps
    seeds: search
    chose: bdqn_ln_td_cons (the best mean of the search seeds, -122.2)
    groups:
      - envs: [Acrobot-v1]
        overrides: {n_timesteps: 30000, policy_kwargs: "dict(net_arch=[64])"}
        arms:
          dqn: {arm: dqn}
          bdqn: {arm: bdqn_zoo}
          bdqn_td: {arm: bdqn_zoo, residual_target: target_difference}
          bdqn_ln: {arm: bdqn_zoo, policy_kwargs: "dict(net_arch=[64], layer_norm=True)"}
          bdqn_w2: {arm: bdqn_zoo, trainable_members: 2}
          bdqn_fit: {arm: bdqn_zoo, merge_trigger: fit}
          bdqn_ln_td: {arm: bdqn_zoo, policy_kwargs: "dict(net_arch=[64], layer_norm=True)", residual_target: target_difference}
          bdqn_cons: {arm: bdqn_zoo, consolidate_every: 10}
          bdqn_ln_cons: {arm: bdqn_zoo, policy_kwargs: "dict(net_arch=[64], layer_norm=True)", consolidate_every: 10}
          bdqn_ln_td_cons:
            arm: bdqn_zoo
            policy_kwargs: "dict(net_arch=[64], layer_norm=True)"
            residual_target: target_difference
            consolidate_every: 10
  report_dropin:
    what: the setting screen_dropin chose, against SB3's DQN
    seeds: report
    chose: nothing
    groups:
      - &dropin_chosen
        envs: [Acrobot-v1]
        overrides: {n_timesteps: 30000, policy_kwargs: "dict(net_arch=[64])"}
        arms:
          bdqn_ln_td_cons:
            arm: bdqn_zoo
            policy_kwargs: "dict(net_arch=[64], layer_norm=True)"
            residual_target: target_difference
            consolidate_every: 10
          dqn: {arm: dqn}
  heldout_dropin:
    what: the same two arms on the held-out seeds
    seeds: held_out
    chose: nothing
    groups:
      - *dropin_chosen
  screen_dropin_nstep:
    what: >-
      n-step returns (n_steps=3) at DQN's settings, against cause 2 (120 merges bound propagation to 120 steps with
      one-step targets, to 360 with three), on the default BDQN, LayerNorm and the setting chosen above, and on DQN
    seeds: search
    chose: >-
      bdqn_ln_td_cons_n3 (the best mean of the search seeds, -104.8); bdqn_ln_n3 (-108.6, the same without target
      differences and consolidation) and dqn_n3 (-119.9) are reported beside it
    groups:
      - envs: [Acrobot-v1]
        overrides: {n_timesteps: 30000, policy_kwargs: "dict(net_arch=[64])", n_steps: 3}
        arms:
          dqn_n3: {arm: dqn}
          bdqn_n3: {arm: bdqn_zoo}
          bdqn_ln_n3: {arm: bdqn_zoo, policy_kwargs: "dict(net_arch=[64], layer_norm=True)"}
          bdqn_ln_td_cons_n3:
            arm: bdqn_zoo
            policy_kwargs: "dict(net_arch=[64], layer_norm=True)"
            residual_target: target_difference
            consolidate_every: 10
  report_dropin_nstep:
    what: >-
      the setting screen_dropin_nstep chose, the same without target differences and consolidation, and DQN with
      n-step returns, beside report_dropin's runs (RL Zoo's DQN block as it is)
    seeds: report
    chose: nothing
    groups:
      - &dropin_nstep
        envs: [Acrobot-v1]
        overrides: {n_timesteps: 30000, policy_kwargs: "dict(net_arch=[64])", n_steps: 3}
        arms:
          bdqn_ln_td_cons_n3:
            arm: bdqn_zoo
            policy_kwargs: "dict(net_arch=[64], layer_norm=True)"
            residual_target: target_difference
            consolidate_every: 10
          bdqn_ln_n3: {arm: bdqn_zoo, policy_kwargs: "dict(net_arch=[64], layer_norm=True)"}
          dqn_n3: {arm: dqn}
  heldout_dropin_nstep:
    what: the same three arms on the held-out seeds, beside heldout_dropin's runs
    seeds: held_out
    chose: nothing
    groups:
      - *dropin_nstep
  screen_dropin_envs:
    what: >-
      the drop-in setting (layer norm, target differences, consolidation, n_steps=3) with RL Zoo's DQN blocks of
      MountainCar-v0 and LunarLander-v3 as they are (two-layer members), beside DQN with the same n-step returns: does
      the setting that reaches the bar on Acrobot-v1 carry over, as a default would have to
    seeds: search
    chose: >-
      nothing: it does not carry over (MountainCar-v0 -200.0 on every seed, LunarLander-v3 -502.3, against DQN with
      n_steps=3 at -99.4 and 178.9), so it is not made the default
    groups:
      - envs: [MountainCar-v0, LunarLander-v3]
        overrides: {n_steps: 3}
        arms:
          bdqn_ln_td_cons_n3:
            arm: bdqn_zoo
            policy_kwargs: "dict(net_arch=[256, 256], layer_norm=True)"
            residual_target: target_difference
            consolidate_every: 10
          dqn_n3: {arm: dqn}
  screen_dropin_envs_ln:
    what: >-
      the same without target differences (layer norm, consolidation, n_steps=3), as bdqn_ln_n3 reached the Acrobot-v1
      bar without them and target differences lose on this package's LunarLander-v3 and MountainCar-v0 blocks;
      consolidation stays, as two-layer members are not affordable by the hundred. On MountainCar-v0 and
      LunarLander-v3 compared with screen_dropin_envs' dqn_n3 runs on the same seeds; on CartPole-v1 (RL Zoo's DQN
      block as it is: target_update_interval=10, but an untrained residual is not merged, so one merge per rollout)
      beside DQN with n_steps=3; on Acrobot-v1 at the drop-in check's settings, beside screen_dropin_nstep's runs
    seeds: search
    chose: >-
      nothing as a default: it learns on all four environments, but is behind DQN with n_steps=3 on CartPole-v1 (234.0
      against 473.1), MountainCar-v0 (-135.0 against -99.4) and LunarLander-v3 (33.6 against 178.9). On Acrobot-v1
      it has the best mean of the drop-in settings (-94.6, against -104.8 with target differences), so it is run on
      the reporting and held-out seeds (report_dropin_ln_cons, heldout_dropin_ln_cons)
    groups:
      - envs: [MountainCar-v0, LunarLander-v3]
        overrides: {n_steps: 3}
        arms:
          bdqn_ln_cons_n3:
            arm: bdqn_zoo
            policy_kwargs: "dict(net_arch=[256, 256], layer_norm=True)"
            consolidate_every: 10
      - envs: [CartPole-v1]
        overrides: {n_steps: 3}
        arms:
          bdqn_ln_cons_n3:
            arm: bdqn_zoo
            policy_kwargs: "dict(net_arch=[256, 256], layer_norm=True)"
            consolidate_every: 10
          dqn_n3: {arm: dqn}
      - envs: [Acrobot-v1]
        overrides: {n_timesteps: 30000, policy_kwargs: "dict(net_arch=[64])", n_steps: 3}
        arms:
          bdqn_ln_cons_n3: {arm: bdqn_zoo, policy_kwargs: "dict(net_arch=[64], layer_norm=True)", consolidate_every: 10}
  screen_dropin_envs_ln_n3:
    what: >-
      the simplest drop-in setting that reaches the Acrobot-v1 bar on the reporting and the held-out seeds
      (bdqn_ln_n3: layer norm and n_steps=3, no consolidation, as a default would have it) with RL Zoo's DQN blocks of
      CartPole-v1, MountainCar-v0 and LunarLander-v3 as they are (two-layer members), beside screen_dropin_envs' and
      screen_dropin_envs_ln's dqn_n3 runs on the same seeds: does it carry over where the consolidated one did not
    seeds: search
    chose: >-
      nothing: behind DQN with n_steps=3 on all three (CartPole-v1 248.9 against 473.1, MountainCar-v0 -143.3 against
      -99.4, LunarLander-v3 23.8 against 178.9), at 4 to 8 times its wall time
    groups:
      - envs: [CartPole-v1, MountainCar-v0, LunarLander-v3]
        overrides: {n_steps: 3}
        arms:
          bdqn_ln_n3: {arm: bdqn_zoo, policy_kwargs: "dict(net_arch=[256, 256], layer_norm=True)"}
  screen_dropin_envs_defaults:
    what: >-
      BDQN's defaults as they are (no option added) with RL Zoo's DQN blocks of CartPole-v1, MountainCar-v0 and
      LunarLander-v3 (two-layer members), beside screen_dropin_envs_ln_n3's runs on the same seeds: is layer norm with
      n_steps=3 better than the defaults for a user who swaps DQN for BDQN, as a change of the defaults needs
    seeds: search
    chose: >-
      nothing as a default: layer norm with n_steps=3 is ahead of the defaults on CartPole-v1 (248.9 against 122.7),
      MountainCar-v0 (-143.3 against -200.0) and LunarLander-v3 (23.8 against -10.1; 7 runs at 06c7361, seeds 101
      and 102 of LunarLander-v3, stopped unfinished twice before, at f0ca1d2). n_steps=3 as a default would refuse
      optimize_memory_usage=True, which SB3's DQN accepts; the BDQN page tells a user who swaps DQN for BDQN what the
      two settings give
    groups:
      - envs: [CartPole-v1, MountainCar-v0, LunarLander-v3]
        arms:
          bdqn: {arm: bdqn_zoo}
  report_dropin_ln_cons:
    what: >-
      the drop-in setting without target differences (layer norm, consolidation, n_steps=3: the best mean of
      screen_dropin_envs_ln on Acrobot-v1), beside report_dropin_nstep's runs
    seeds: report
    chose: nothing
    groups:
      - &dropin_ln_cons
        envs: [Acrobot-v1]
        overrides: {n_timesteps: 30000, policy_kwargs: "dict(net_arch=[64])", n_steps: 3}
        arms:
          bdqn_ln_cons_n3: {arm: bdqn_zoo, policy_kwargs: "dict(net_arch=[64], layer_norm=True)", consolidate_every: 10}
  heldout_dropin_ln_cons:
    what: the same on the held-out seeds, beside heldout_dropin_nstep's runs
    seeds: held_out
    chose: nothing
    groups:
      - *dropin_ln_cons
  screen_block:
    what: >-
      the options on this package's blocks where BDQN is behind (LunarLander-v3) or diverges (MountainCar-v0: layer
      norm and target differences)
    seeds: search
    chose: >-
      layer_norm=True for LunarLander-v3 (the one option ahead of the block alone on the search seeds' mean, 151.4
      against 110.6); nothing for MountainCar-v0 (the block alone, -142.3, ahead of every option run). 30 of its 39
      runs made, at d81d84b: the window (bdqn_w2) was stopped for its cost, and bdqn_ln_td_cons is not run.
    groups:
      - envs: [LunarLander-v3, MountainCar-v0]
        overrides: {policy_kwargs: "dict(net_arch=[256])"}
        arms:
          bdqn: {arm: bdqn}
          bdqn_ln: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], layer_norm=True)"}
          bdqn_td: {arm: bdqn, residual_target: target_difference}
          bdqn_ln_td: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], layer_norm=True)", residual_target: target_difference}
      - envs: [LunarLander-v3, MountainCar-v0]
        overrides: {policy_kwargs: "dict(net_arch=[256])"}
        arms:
          bdqn_ln_td_cons:
            arm: bdqn
            policy_kwargs: "dict(net_arch=[256], layer_norm=True)"
            residual_target: target_difference
            consolidate_every: 10
      - envs: [LunarLander-v3]
        overrides: {policy_kwargs: "dict(net_arch=[256])"}
        arms:
          bdqn_cons: {arm: bdqn, consolidate_every: 10}
          bdqn_fit: {arm: bdqn, merge_trigger: fit}
          bdqn_w2: {arm: bdqn, trainable_members: 2}
  screen_block_small:
    what: >-
      layer norm on this package's Acrobot-v1 and CartPole-v1 blocks (screen_block ran it on the other two), beside
      the block alone on the same seeds and commit, before one combination runs on all four environments
    seeds: search
    chose: >-
      layer_norm=True for CartPole-v1 (500.0 on every search seed, against 298.3); on Acrobot-v1 the two are level
      (-79.3 against -79.8), so the block with layer_norm goes on as the simpler one setting across three environments
    groups:
      - envs: [Acrobot-v1]
        arms:
          bdqn: {arm: bdqn}
          bdqn_ln: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], residual_init='warm_start', layer_norm=True)"}
      - envs: [CartPole-v1]
        arms:
          bdqn: {arm: bdqn}
          bdqn_ln: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], layer_norm=True)"}
  report_block:
    what: >-
      the setting the search stages chose, per environment (layer_norm=True on the CartPole-v1, Acrobot-v1 and
      LunarLander-v3 blocks; MountainCar-v0's block alone, which the classic suite ran on these seeds), on the
      reporting seeds; the classic suite's bdqn and dqn runs on the same seeds (classic_suite_runs.csv) stand beside it
    seeds: report
    chose: nothing
    groups:
      - envs: [CartPole-v1]
        arms:
          bdqn_ln: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], layer_norm=True)"}
      - envs: [Acrobot-v1]
        arms:
          bdqn_ln: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], residual_init='warm_start', layer_norm=True)"}
      - envs: [LunarLander-v3]
        arms:
          bdqn_ln: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], layer_norm=True)"}
  heldout_block:
    what: >-
      the chosen setting per environment and RL Zoo's DQN block on the held-out seeds, the cheapest environments first
    seeds: held_out
    chose: nothing
    groups:
      - envs: [CartPole-v1]
        arms:
          bdqn_ln: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], layer_norm=True)"}
          dqn: {arm: dqn}
      - envs: [MountainCar-v0]
        arms:
          bdqn: {arm: bdqn}
          dqn: {arm: dqn}
      - envs: [Acrobot-v1]
        arms:
          bdqn_ln: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], residual_init='warm_start', layer_norm=True)"}
          dqn: {arm: dqn}
      - envs: [LunarLander-v3]
        arms:
          bdqn_ln: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], layer_norm=True)"}
          dqn: {arm: dqn}
  screen_block_nstep:
    what: >-
      n-step returns (n_steps=3) on this package's blocks as they are now (layer_norm=True on CartPole-v1, Acrobot-v1
      and LunarLander-v3), against cause 2, beside the blocks' runs of screen_block and screen_block_small on the same
      seeds
    seeds: search
    chose: >-
      nothing: behind the blocks alone on every environment's mean (CartPole-v1 257.2 against 500.0, MountainCar-v0
      -171.2 against -142.3, Acrobot-v1 -81.6 against -79.3, LunarLander-v3 115.7 against 151.4)
    groups:
      - envs: [CartPole-v1]
        arms:
          bdqn_ln_n3: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], layer_norm=True)", n_steps: 3}
      - envs: [MountainCar-v0]
        arms:
          bdqn_n3: {arm: bdqn, n_steps: 3}
      - envs: [Acrobot-v1]
        arms:
          bdqn_ln_n3: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], residual_init='warm_start', layer_norm=True)", n_steps: 3}
      - envs: [LunarLander-v3]
        arms:
          bdqn_ln_n3: {arm: bdqn, policy_kwargs: "dict(net_arch=[256], layer_norm=True)", n_steps: 3}
  screen_block_two_layer:
    what: >-
      two-layer members (net_arch=[256, 256], DQN's network) on this package's LunarLander-v3 block, where BDQN is
      furthest behind DQN on the held-out seeds (-161.7), against cause 1: does a member that can fit more fit its
      Bellman residual better than a zero member (the last merge's relative fit error, 0.97 with one layer)? Beside
      screen_block's bdqn_ln runs (the block as it is now) on the same seeds
    seeds: search
    chose: >-
      nothing: the members fit a little better (a relative fit error of 0.89 at the last merge, against 0.97), but the
      mean falls to 57.2 against 151.4 and the sum overestimates the start state's value (91.4 against a discounted
      return of 26.3)
    groups:
      - envs: [LunarLander-v3]
        arms:
          bdqn_ln_2l: {arm: bdqn, policy_kwargs: "dict(net_arch=[256, 256], layer_norm=True)"}
  screen_block_double:
    what: >-
      Double BDQN (double_q=True: the greedy action of the next state by Q~, its value by Q^T) on this package's
      blocks of the two environments where BDQN is behind DQN on the held-out seeds (LunarLander-v3 -161.7, Acrobot-v1
      -9.2), against the overestimation that the start-state diagnostic shows where members fit better. Beside the
      blocks' runs of screen_block (bdqn_ln) and screen_block_small on the same seeds
    seeds: search
    chose: >-
      nothing: behind the blocks alone on both (LunarLander-v3 44.9 against 151.4, Acrobot-v1 -85.6 against -79.3);
      the start-state values are no closer to the returns than without it (61.5 against 46.6 on LunarLander-v3)
    groups:
      - envs: [LunarLander-v3, Acrobot-v1]
        arms:
          bdqn_double: {arm: bdqn, double_q: true}
  screen_block_window:
    what: >-
      the corrective window (trainable_members=2: the last merged member keeps training, i-DQN's chain of two
      Bellman backups at once) on this package's blocks of the two environments where BDQN is behind DQN on the
      held-out seeds (LunarLander-v3 -161.7, Acrobot-v1 -9.2), against causes 1 and 2, now that the frozen members'
      sum is cached with a window (screen_block stopped its bdqn_w2 run for its cost). Beside the blocks' runs of
      screen_block (bdqn_ln) and screen_block_small on the same seeds
    seeds: search
    chose: >-
      nothing: behind the block on LunarLander-v3's mean (129.1 against 151.4; 175.6 and 183.3 on seeds 100 and 101,
      28.5 on seed 102) and level on Acrobot-v1 (-79.8 against -79.3); the last merge's relative fit error stays at
      0.98-0.99 (cause 1 stands), the targets are smaller (RMS 1.74 against 3.48 on LunarLander-v3)
    groups:
      - envs: [LunarLander-v3, Acrobot-v1]
        arms:
          bdqn_w2: {arm: bdqn, trainable_members: 2}
  report_block_window:
    what: >-
      the corrective window (trainable_members=2) on this package's LunarLander-v3 block, on the reporting seeds,
      beside report_block's bdqn_ln runs (the block as it is) and the classic suite's dqn runs on the same seeds.
      Started while screen_block_window's third LunarLander-v3 search seed was still running, and reported as it came
      out: the choice stays the search seeds' alone. That third seed then put the window behind the block on the
      search seeds' mean, so the held-out seeds were not run
    seeds: report
    chose: nothing
    groups:
      - envs: [LunarLander-v3]
        arms:
          bdqn_w2: {arm: bdqn, trainable_members: 2}
  screen_block_acrobot:
    what: >-
      the options not yet screened on this package's Acrobot-v1 block, where BDQN is behind DQN on the reporting and
      the held-out seeds (-4.0 and -9.2) and every setting screened so far ends near -80 with a last-merge relative
      fit error of 0.97-1.00: target differences (earlier members' fit errors leave the next target), fit-triggered
      merges (a residual trains up to four intervals while it does not fit) and consolidation (the sum distilled into
      one network every 10 merges). Beside screen_block_small's bdqn_ln runs (the block as it is) on the same seeds
    seeds: search
    chose: >-
      nothing: each is behind the block on the search seeds' mean (target differences -97.2, fit-triggered merges
      -89.7, consolidation -82.0, against -79.3). With target differences the members fit (a last-merge relative fit
      error of 0.02-0.11), but what they fit has shrunk to an RMS of 2e-5 to 6e-5 (the block's residual: 0.6-1.4), so
      the sum stops moving; the other two leave the fit error at 0.71-1.00
    groups:
      - envs: [Acrobot-v1]
        arms:
          bdqn_td: {arm: bdqn, residual_target: target_difference}
          bdqn_fit: {arm: bdqn, merge_trigger: fit}
          bdqn_cons: {arm: bdqn, consolidate_every: 10}
  screen_block_window4:
    what: >-
      a wider corrective window (trainable_members=4: the last three merged members keep training, i-DQN's chain of
      four Bellman backups at once) on this package's Acrobot-v1 block, after a probe of it on seed 100 scored -75.5
      against the block's -79.8 (the window of two: -78.8). Beside screen_block_small's bdqn_ln runs (the block as it
      is) on the same seeds. Seed 100's run is that probe (the same commit, settings and protocol), relabelled
    seeds: search
    chose: >-
      nothing: behind the block on the search seeds' mean (-83.8 against -79.3: -75.5, -88.2, -87.5), as seed 100
      alone would not have shown; the last merge's relative fit error stays at 0.99-1.01, at 799-957 CPU seconds of
      learn (the block's held-out runs: 190-225)
    groups:
      - envs: [Acrobot-v1]
        arms:
          bdqn_w4: {arm: bdqn, trainable_members: 4}
  screen_dqn_at_block:
    what: >-
      a reference, not an option: SB3's DQN with this package's Acrobot-v1 and LunarLander-v3 blocks' network (one
      hidden layer of 256), C and gradient steps (16 every 4 environment steps, 400,000 in all), where BDQN is behind
      DQN with RL Zoo's block on the held-out seeds. Is the gap the boosted sum, or the settings that make members
      affordable? Beside the blocks' runs (screen_block's bdqn_ln, screen_block_small's bdqn_ln) and, on
      LunarLander-v3, DQN with RL Zoo's block on the same seeds. The runs ran through the suite's queue (labels
      dqn_blk and dqn, the same commit, settings and protocol), relabelled
    seeds: search
    chose: >-
      nothing (references): at the blocks' settings DQN is behind the blocks on the search seeds' mean (Acrobot-v1
      -81.8 against -79.3, LunarLander-v3 122.9 against 151.4); with RL Zoo's block it scores 181.2 on
      LunarLander-v3
    groups:
      - envs: [LunarLander-v3]
        arms:
          dqn_blk: {arm: dqn, policy_kwargs: "dict(net_arch=[256])", target_update_interval: 1000, gradient_steps: 16}
          dqn: {arm: dqn}
      - envs: [Acrobot-v1]
        arms:
          dqn_blk: {arm: dqn, policy_kwargs: "dict(net_arch=[256])", gradient_steps: 16}
