/arm/segment_26:
  ros__parameters:
    format_version: 2
    segment_index: 26
    n_segments: 40
    k_w: [2.787702267534438, 0.9921081588699928, -10.0]
    k_v: [1.8092916148883649, -8.350520285326859, 1.6435182848745116]
    k_w_left_lost: [0.0, 0.9921081588699928, -10.0]
    k_v_left_lost: [0.0, -8.350520285326859, 1.6435182848745116]
    k_w_right_lost: [2.787702267534438, 0.9921081588699928, 0.0]
    k_v_right_lost: [1.8092916148883649, -8.350520285326859, 0.0]
    k_w_both_lost: [0.0, 10.0, 0.0]
    k_v_both_lost: [0.0, -10.0, 0.0]
    control_rate_hz: 100.0
    bc: paper
    method: fault_tolerant
    gamma_objective: 0.16101967467422076
    gamma_paper_plant: 1.8019349092340653
    model_hash: sha256:86e1c756e68a5cc70de838ff7143af747844a54ae8d220e7dc186bf24d1355e4
