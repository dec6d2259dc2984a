# The training core's science check (RESULTS.md): is the pseudo-supervision wired to the right
# tensors? NLSPN-tiny on the synthetic MS2 set, whose semi-dense GT has nothing in the sky and
# large holes in rain, while its dense GT covers every pixel: L_base alone vs L_base + L_SI vs
# the full COPS loss (stage-wise L_SI then L_contr), three seeds each, evaluated against both.
name: science_check
description: >-
  L_base vs L_base + L_SI vs the full COPS loss on the synthetic MS2 set, 3 seeds, evaluated
  against the semi-dense GT and the dense GT. Evidence of wiring, not a target to tune.
base:
  preset: paper
  overrides:
    network.name: nlspn
    data.dataset: ms2
    data.modality: thermal
cells:
  - label: L_base
    overrides:
      loss.contrastive.enabled: false
      loss.scale_invariant.enabled: false
  - label: L_base + L_SI
    overrides:
      loss.contrastive.enabled: false
      loss.scale_invariant.enabled: true
  - label: L_base + L_SI + L_contr (COPS)
    overrides:
      loss.contrastive.enabled: true
      loss.scale_invariant.enabled: true
seeds: [0, 1, 2]
objective:
  metric: test/all/rmse
mode: grid
profiles:
  paper:
    description: the same comparison on MS2 (no dense GT there, so only the semi-dense rows fill)
  synthetic:
    description: NLSPN-tiny on the synthetic MS2 set, a few minutes per trial on a CPU
    preset: synthetic
    overrides:
      trainer.max_epochs: 6
table:
  caption: Science check on the synthetic MS2 set (NLSPN-tiny, thermal; 3 seeds).
  key_title: Method
  metric_title: Metrics
  columns:
    - id: loss
      title: Loss objectives
  conditions:
    id: evaluation
    title: Evaluated on
    values:
      - {value: rain, text: "Rain, semi-dense GT"}
      - {value: all, text: "All, semi-dense GT", shade: true}
      - {value: rain/dense, text: "Rain, dense GT"}
      - {value: all/dense, text: "All, dense GT", shade: true}
  metrics: [rmse, mae]
  baseline: {loss.contrastive.enabled: false, loss.scale_invariant.enabled: false}
