# The paper's table of COPS on three networks: baseline (the network's own loss) vs ours
# (L_base + the stage-wise COPS terms), on MS2 (outdoor) and ViViD (indoor), thermal+LiDAR.
name: cops_networks
description: >-
  NLSPN, GuideNet and LRRU, baseline vs COPS, on MS2 and ViViD (thermal).
base:
  preset: paper
  overrides:
    data.modality: thermal
cells:
  - label: "{data.dataset} {network.name} baseline"
    grid:
      data.dataset: [ms2, vivid]
      network.name: [nlspn, guidenet, lrru]
    overrides:
      loss.contrastive.enabled: false
      loss.scale_invariant.enabled: false
  - label: "{data.dataset} {network.name} ours"
    grid:
      data.dataset: [ms2, vivid]
      network.name: [nlspn, guidenet, lrru]
    overrides:
      loss.contrastive.enabled: true
      loss.scale_invariant.enabled: true
seeds: [0]
objective:
  metric: test/all/rmse
mode: grid
profiles:
  paper:
    description: the paper's setting; ViViD cells read data/ViViD for 50 epochs
    when:
      - match: {data.dataset: vivid}
        overrides:
          data.root: data/ViViD
          data.crop: null
          data.pseudo_model: depth-anything-v2-metric-indoor-large
          trainer.max_epochs: 50
  synthetic:
    description: the same cells on the synthetic MS2 and ViViD sets with tiny networks
    preset: synthetic
    # 15 training batches per epoch keep `make demo` (8 cells, 2 workers) under 10 min on 2 cores.
    overrides:
      trainer.limit_train_batches: 15
    when:
      - match: {data.dataset: vivid}
        overrides:
          data.root: cops-runs/data/synthetic-vivid
          data.synthesize.preset: vivid

# The table this sweep regenerates (cops.tables.TableSpec; `cops-sweep table`). Key columns,
# groups and conditions refer to the cells' resolved config; `paper` names the paper's CSV.
table:
  caption: COPS integrated with NLSPN, GuideNet and LRRU on the MS2 and ViViD datasets.
  paper: cops_vs_baseline.csv
  blocks:
    id: dataset
    title: Dataset
    key: data.dataset
    values: {ms2: {text: MS2, latex: "$\\text{MS}^2$"}, vivid: ViViD}
  columns:
    - id: method
      title: Methods
      key: network.name
      values: {nlspn: NLSPN, guidenet: GuideNet, lrru: LRRU}
  groups:
    - id: baseline
      text: Baseline
      where: {loss.contrastive.enabled: false, loss.scale_invariant.enabled: false}
    - id: ours
      text: Ours
      where: {loss.contrastive.enabled: true, loss.scale_invariant.enabled: true}
      compare_to: baseline
  metrics: [rmse, mae, irmse, imae]
  highlight: none
  csv_layout: long
  group_column: variant
  plots:
    - {kind: bars, metrics: [rmse]}
