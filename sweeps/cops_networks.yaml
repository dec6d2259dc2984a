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
    when:
      - match: {data.dataset: vivid}
        overrides:
          data.root: cops-runs/data/synthetic-vivid
          data.synthesize.preset: vivid
