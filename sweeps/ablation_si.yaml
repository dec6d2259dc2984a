# The paper's ablation of the scale-invariant pseudo-depth loss (Table: alpha).
# NLSPN (ResNet-18) on MS2 thermal; L_contr off so that only L_SI varies.
name: ablation_si
description: >-
  L_base vs L_base + L_SI on all pseudo-depth pixels vs on a sampled fraction alpha.
  NLSPN ResNet-18, MS2 thermal.
base:
  preset: paper
  overrides:
    network.name: nlspn
    network.options.backbone: resnet18
    data.dataset: ms2
    data.modality: thermal
    loss.contrastive.enabled: false
cells:
  - label: L_base
    overrides:
      loss.scale_invariant.enabled: false
      loss.scale_invariant.alpha: null
  - label: L_base + L_SI (all pixels)
    overrides:
      loss.scale_invariant.alpha: null
  - label: "L_base + L_SI (alpha={loss.scale_invariant.alpha})"
    grid:
      loss.scale_invariant.alpha: [0.10, 0.15, 0.20, 0.25, 0.30]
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
