# The paper's ViViD benchmark (indoor): seven published networks (no BP-Net), thermal+LiDAR
# and RGB+LiDAR, each with its own loss only, tested on indoor-bright and indoor-dark.
name: benchmark_vivid
description: >-
  Seven depth-completion networks on ViViD (indoor), thermal vs RGB, tested on bright and
  dark sequences and on all test images pooled.
base:
  preset: paper
  overrides:
    data.dataset: vivid
    loss.contrastive.enabled: false
    loss.scale_invariant.enabled: false
cells:
  - label: "{network.name} {data.modality}"
    grid:
      network.name: [cspn, s2d, nlspn, guidenet, dyspn, completionformer, lrru]
      data.modality: [thermal, rgb]
seeds: [0]
objective:
  metric: test/all/rmse
mode: grid
profiles:
  paper:
    description: ViViD as prepared by the MS2/ViViD authors; 50 epochs (method.md section 6)
    overrides:
      data.root: data/ViViD
      data.crop: null
      data.pseudo_model: depth-anything-v2-metric-indoor-large
      trainer.max_epochs: 50
  synthetic:
    description: the same grid on the synthetic ViViD set with tiny networks, minutes on a CPU
    preset: synthetic
    overrides:
      data.root: cops-runs/data/synthetic-vivid
      data.synthesize.preset: vivid
