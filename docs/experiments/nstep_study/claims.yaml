# Paper claims checked by `python -m deepsea_rl.study aggregate` (deepsea_rl/study/claims.py).
# Read by the aggregation only; not a train.py option. Copy this file, add your own claims and
# pass it with --claims FILE (or study.aggregate.claims=FILE in the sweep).
#
# A claim selects runs by attributes: a config-group choice (env: dte) or a config value
# (algo.nstep: 5, algo.tau: 0.005). The claim-level `where` applies to every group of the claim.
# Metrics: straight_deviation, s_deviation, s_tight_deviation, straight_speed, s_speed,
# s_tight_speed, s_tight_completion, obstacle_completion, multidir_completion (8 directions), or a
# dotted path into metrics.json (e.g. obstacles.collision_rate; then give higher_is_better).
# Types:
#   better   `group` is better than every `versus` group (bootstrap CI of the difference of the
#            statistic lies on the claimed side of 0);
#   best     `best` is the best value of `key` among the runs matching `where` (better than each
#            other value, as above);
#   at_least / at_most   the group's statistic vs `value` (its CI entirely above / below).
# Verdict: holds / does not hold / inconclusive (CI straddles, fewer than min_seeds seeds, or no
# runs match a group). `paper` values are shown beside ours; rates are fractions.
min_seeds: 3  # a group with fewer seeds (runs) makes its claim inconclusive
statistic: mean  # mean | iqm (per claim: statistic: iqm)
claims:
  - id: dte_beats_roe_ope_obstacles
    claim: "DTE > ROE and OPE on obstacle completion"
    source: "Table 5 (n = 1)"
    type: better
    metric: obstacle_completion
    where: {algo.nstep: 1}
    group: {label: DTE, where: {env: dte}, paper: 0.854}
    versus:
      - {label: ROE, where: {env: roe}, paper: 0.0}
      - {label: OPE, where: {env: ope}, paper: 0.066}

  - id: dte_beats_roe_ope_multidir
    claim: "DTE > ROE and OPE on the 8-direction test"
    source: "Sec. 4.2 (n = 1; the paper tests DTE only)"
    type: better
    metric: multidir_completion
    where: {algo.nstep: 1}
    group: {label: DTE, where: {env: dte}, paper: 0.7263}
    versus:
      - {label: ROE, where: {env: roe}}
      - {label: OPE, where: {env: ope}}

  - id: n5_best_multidir
    claim: "n = 5 is the best n on the 8-direction test"
    source: "Table 7 (DTE)"
    type: best
    metric: multidir_completion
    key: algo.nstep
    best: 5
    where: {env: dte}
    paper: {1: 0.7263, 2: 0.7785, 3: 0.9385, 4: 0.9945, 5: 0.9998, 6: 0.9680}

  - id: n5_best_straight_deviation
    claim: "n = 5 is the best n on straight-path deviation"
    source: "Table 6 (DTE)"
    type: best
    metric: straight_deviation
    key: algo.nstep
    best: 5
    where: {env: dte}
    paper: {1: 0.413, 2: 0.149, 3: 0.148, 4: 0.144, 5: 0.128, 6: 0.150}

  - id: n1_worse_straight_deviation
    claim: "n = 1 is worse than n = 5 on straight-path deviation"
    source: "Table 6 (DTE)"
    type: better
    metric: straight_deviation
    where: {env: dte}
    group: {label: "n = 5", where: {algo.nstep: 5}, paper: 0.128}
    versus:
      - {label: "n = 1", where: {algo.nstep: 1}, paper: 0.413}

  - id: n1_worse_s_deviation
    claim: "n = 1 is worse than n = 5 on S-path deviation"
    source: "Table 6 (DTE)"
    type: better
    metric: s_deviation
    where: {env: dte}
    group: {label: "n = 5", where: {algo.nstep: 5}, paper: 0.195}
    versus:
      - {label: "n = 1", where: {algo.nstep: 1}, paper: 0.603}

  - id: n5_beats_n1_multidir
    claim: "n = 5 > n = 1 on the 8-direction test"
    source: "Table 7 (DTE)"
    type: better
    metric: multidir_completion
    where: {env: dte}
    group: {label: "n = 5", where: {algo.nstep: 5}, paper: 0.9998}
    versus:
      - {label: "n = 1", where: {algo.nstep: 1}, paper: 0.7263}

  - id: n5_multidir_at_least_99
    claim: "DTE, n = 5 completes at least 99 % of the 8-direction test"
    source: "Table 7 (DTE): 99.98 %"
    type: at_least
    metric: multidir_completion
    value: 0.99
    group: {label: "n = 5", where: {env: dte, algo.nstep: 5}, paper: 0.9998}
