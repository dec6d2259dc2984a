# The paper's MS2 benchmark: eight published networks, thermal+LiDAR and RGB+LiDAR, each
# trained with its own loss only (no COPS terms) and tested on day, night and rain.
name: benchmark_ms2
description: >-
  Eight depth-completion networks on MS2, thermal vs RGB, tested per condition (day, night,
  rain) and on all test images pooled.
base:
  preset: paper
  overrides:
    data.dataset: ms2
    loss.contrastive.enabled: false
    loss.scale_invariant.enabled: false
cells:
  - label: "{network.name} {data.modality}"
    grid:
      network.name: [cspn, s2d, nlspn, guidenet, dyspn, completionformer, lrru, bpnet]
      data.modality: [thermal, rgb]
seeds: [0]
objective:
  metric: test/all/rmse
mode: grid
profiles:
  paper:
    description: the paper's setting (method.md section 6)
  synthetic:
    description: the same grid on the synthetic MS2 set with tiny networks, minutes on a CPU
    preset: synthetic
