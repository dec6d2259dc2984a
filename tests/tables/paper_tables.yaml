# The `table:` blocks of the six paper experiments (the same text goes in sweeps/<name>.yaml).
ablation_contr:
  caption: Performance comparisons of the index number n and maximum margin psi_max in depth-aware contrastive learning (NLSPN ResNet-18, MS2 thermal).
  paper: ablation_contr.csv
  key_title: Method
  metric_title: Metrics
  columns:
    - id: loss
      title: Loss objectives
      key: loss.contrastive.enabled
      merge: true
      values:
        false: {text: L_base, latex: "$L_{base}$", csv: L_base}
        true: {text: L_base + L_contr, latex: "$L_{base} + L_{contr}$", csv: L_base+L_contr}
    - id: n
      title: {text: n, latex: "$n$"}
      key: loss.contrastive.n
      when: {loss.contrastive.enabled: true}
    - id: psi_max
      title: {text: ψ_max, latex: "$\\psi_{max}$"}
      key: loss.contrastive.psi_max
      when: {loss.contrastive.enabled: true}
  metrics: [rmse, mae]
  baseline: {loss.contrastive.enabled: false}
  plots:
    - kind: line
      x: loss.contrastive.n
      x_label: n (samples per pseudo-class)
      where: {loss.contrastive.enabled: true, loss.contrastive.psi_max: null}
      metrics: [rmse]
      references: [{where: {loss.contrastive.enabled: false}, label: L_base}]
    - kind: line
      x: loss.contrastive.psi_max
      x_label: psi_max (upper class margin)
      where: {loss.contrastive.enabled: true, loss.contrastive.n: 60}
      metrics: [rmse]
      references:
        - {where: {loss.contrastive.enabled: false}, label: L_base}
        - {where: {loss.contrastive.enabled: true, loss.contrastive.n: 60, loss.contrastive.psi_max: null}, label: no psi_max}

ablation_si:
  caption: Performance comparison of the random sampling ratio alpha in pseudo-depth supervision (NLSPN ResNet-18, MS2 thermal).
  paper: ablation_si.csv
  key_title: Method
  metric_title: Metrics
  columns:
    - id: loss
      title: Loss objectives
      key: loss.scale_invariant.enabled
      merge: true
      values:
        false: {text: L_base, latex: "$L_{base}$", csv: L_base}
        true: {text: L_base + L_SI, latex: "$L_{base} + L_{SI}$", csv: L_base+L_SI}
    - id: alpha
      title: {text: α, latex: "$\\alpha$"}
      key: loss.scale_invariant.alpha
      when: {loss.scale_invariant.enabled: true}
      decimals: 2
  metrics: [rmse, mae]
  baseline: {loss.scale_invariant.enabled: false}
  plots:
    - kind: line
      x: loss.scale_invariant.alpha
      x_label: alpha (sampled fraction of pseudo-depth pixels)
      where: {loss.scale_invariant.enabled: true}
      metrics: [rmse]
      references:
        - {where: {loss.scale_invariant.enabled: false}, label: L_base}
        - {where: {loss.scale_invariant.enabled: true, loss.scale_invariant.alpha: null}, label: all pixels}

ablation_methods:
  caption: Performance comparison of the combinations of the proposed losses on NLSPN (ResNet-34, MS2 thermal).
  paper: ablation_methods.csv
  columns:
    - id: network
      title: {text: Method (L_base), latex: "Method ($L_{base}$)"}
      key: network.name
      merge: true
      values: {nlspn: NLSPN (ResNet-34)}
    - {id: l_contr, title: {text: L_contr, latex: "$L_{contr}$"}, key: loss.contrastive.enabled, check: true}
    - {id: l_si, title: {text: L_SI, latex: "$L_{SI}$"}, key: loss.scale_invariant.enabled, check: true}
  metrics: [rmse, mae]
  baseline: {loss.contrastive.enabled: false, loss.scale_invariant.enabled: false}

benchmark_ms2:
  caption: Depth completion results on the evaluation set of the MS2 dataset.
  paper: ms2_benchmark.csv
  columns:
    - id: method
      title: Methods
      key: network.name
      merge: true
      values: &networks
        cspn: CSPN
        s2d: S2D
        nlspn: NLSPN
        guidenet: GuideNet
        dyspn: DySPN
        completionformer: CompletionFormer
        lrru: LRRU
        bpnet: BP-Net
  conditions:
    id: testset
    title: TestSet
    values:
      - {value: day, text: Day}
      - {value: night, text: Night}
      - {value: rain, text: Rain}
      - {value: all, text: Average, shade: true}
  groups:
    - {id: thr, text: Thermal + LiDAR, where: {data.modality: thermal}}
    - {id: rgb, text: RGB + LiDAR, where: {data.modality: rgb}}
  metrics: [rmse, mae, irmse, imae]
  highlight_conditions: [all]
  plots:
    - {kind: bars, metrics: [rmse]}
    - {kind: bars, metrics: [mae]}

benchmark_vivid:
  caption: Depth completion results on the evaluation set of the ViViD dataset.
  paper: vivid_benchmark.csv
  columns:
    - id: method
      title: Methods
      key: network.name
      merge: true
      values: *networks
  conditions:
    id: testset
    title: TestSet
    values:
      - {value: bright, text: Indoor-bright}
      - {value: dark, text: Indoor-dark}
      - {value: all, text: Average, shade: true}
  groups:
    - {id: thr, text: Thermal + LiDAR, where: {data.modality: thermal}}
    - {id: rgb, text: RGB + LiDAR, where: {data.modality: rgb}}
  metrics: [rmse, mae, irmse, imae]
  highlight_conditions: [all]
  plots:
    - {kind: bars, metrics: [rmse]}
    - {kind: bars, metrics: [mae]}

cops_networks:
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
