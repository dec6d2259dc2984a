# A search over the COPS hyper-parameters and the network, judged on validation RMSE (never on
# the test sets), with TPE and median pruning after each epoch.
name: search_cops
description: >-
  TPE over n, psi_max, alpha, w_pseudo and the network (NLSPN, GuideNet, LRRU) on MS2
  thermal, with median pruning on val/rmse.
base:
  preset: paper
  overrides:
    data.dataset: ms2
    data.modality: thermal
seeds: [0]
objective:
  metric: val/rmse
mode: search
search:
  sampler:
    name: tpe
    seed: 0
    n_startup_trials: 10
    multivariate: true
    constant_liar: true
  space:
    loss.contrastive.n:
      type: int
      low: 30
      high: 90
      step: 15
    loss.contrastive.psi_max:
      type: int
      low: 5
      high: 40
      step: 5
    loss.scale_invariant.alpha:
      type: float
      low: 0.05
      high: 0.5
    loss.w_pseudo:
      type: float
      low: 0.05
      high: 0.5
      log: true
    network.name:
      type: choice
      choices: [nlspn, guidenet, lrru]
  n_trials: 60
  pruner:
    name: median
    n_startup_trials: 5
    n_warmup_steps: 5
profiles:
  paper:
    description: the paper's setting, 60 trials
  synthetic:
    description: a small search on the synthetic MS2 set with tiny networks
    preset: synthetic
    # 15 training batches per epoch keep `make demo` (8 cells, 2 workers) under 10 min on 2 cores.
    overrides:
      trainer.limit_train_batches: 15
    n_trials: 8
