# The paper's ablation of the depth-aware contrastive loss (Table: n / psi_max).
# NLSPN (ResNet-18) on MS2 thermal; L_SI off so that only L_contr varies.
name: ablation_contr
description: >-
  L_base vs L_base + L_contr: the number of samples per pseudo-class n (no upper margin),
  then the upper class margin psi_max at n = 60. NLSPN ResNet-18, MS2 thermal.
base:
  preset: paper
  overrides:
    network.name: nlspn
    network.options.backbone: resnet18
    data.dataset: ms2
    data.modality: thermal
    loss.scale_invariant.enabled: false
cells:
  - label: L_base
    overrides:
      loss.contrastive.enabled: false
      loss.contrastive.n: null
      loss.contrastive.psi_max: null
  - label: "L_base + L_contr (n={loss.contrastive.n})"
    grid:
      loss.contrastive.n: [45, 60, 75, 90]
    overrides:
      loss.contrastive.psi_max: null
  - label: "L_base + L_contr (n=60, psi_max={loss.contrastive.psi_max})"
    grid:
      loss.contrastive.psi_max: [10, 20, 30]
    overrides:
      loss.contrastive.n: 60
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
