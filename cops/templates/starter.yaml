# A sweep spec (docs/specs.md documents every key). Check it with
#   cops-sweep validate __NAME__ --profile synthetic
# and run it with
#   cops-sweep run __NAME__ --profile synthetic --workers 2
name: __NAME__                   # the study is __NAME__@<profile>
description: What this experiment compares.

# What every cell starts from: a preset and dotted config overrides.
base:
  preset: paper                  # MS2 thermal, NLSPN ResNet-34, the full COPS loss
  overrides:
    network.name: nlspn

# The table's rows. An explicit cell has a label and overrides; a grid cell gives one row
# per value ({key} in its label is replaced by the row's value).
cells:
  - label: L_base
    overrides: {loss.contrastive.enabled: false}
  - label: L_base + L_contr (n={loss.contrastive.n})
    grid: {loss.contrastive.n: [45, 60, 75]}

seeds: [0, 1, 2]                 # every cell is trained once per seed
objective: {metric: test/all/rmse}   # what ranks the cells (lower is better for rmse)

# Each profile is its own study: `paper` (the default) and a quick synthetic one.
profiles:
  paper: {}
  synthetic:
    preset: synthetic            # the embedded synthetic MS2 set, tiny networks, a CPU
    description: the same grid on the synthetic MS2 set with tiny networks
    overrides: {trainer.max_epochs: 4}
    seeds: [0]

# How `cops-sweep table` lays the results out.
table:
  caption: The contrastive loss's index number n.
  columns:
    - id: loss
      title: Loss objectives
      key: loss.contrastive.enabled
      values: {false: L_base, true: L_base + L_contr}
    - id: n
      title: n
      key: loss.contrastive.n
      when: {loss.contrastive.enabled: true}   # a dash for L_base
  metrics: [rmse, mae]
