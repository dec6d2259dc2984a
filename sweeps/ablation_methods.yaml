# The paper's ablation of the two COPS terms on NLSPN (ResNet-34), MS2 thermal: each on or off.
# With both on, the schedule is stage-wise (L_SI in the first half of the epochs, L_contr after).
name: ablation_methods
description: >-
  NLSPN ResNet-34 on MS2 thermal with L_contr and L_SI each on or off (stage-wise when both).
base:
  preset: paper
  overrides:
    network.name: nlspn
    network.options.backbone: resnet34
    data.dataset: ms2
    data.modality: thermal
cells:
  - label: NLSPN (ResNet-34)
    overrides:
      loss.contrastive.enabled: false
      loss.scale_invariant.enabled: false
  - label: NLSPN (ResNet-34) + L_contr
    overrides:
      loss.contrastive.enabled: true
      loss.scale_invariant.enabled: false
  - label: NLSPN (ResNet-34) + L_SI
    overrides:
      loss.contrastive.enabled: false
      loss.scale_invariant.enabled: true
  - label: NLSPN (ResNet-34) + L_contr + L_SI (stage-wise)
    overrides:
      loss.contrastive.enabled: true
      loss.scale_invariant.enabled: true
seeds: [0]
objective:
  metric: test/all/rmse
mode: grid
profiles:
  paper:
    description: the paper's setting (method.md section 6)
  synthetic:
    description: the same cells on the synthetic MS2 set with tiny networks, minutes on a CPU
    preset: synthetic
