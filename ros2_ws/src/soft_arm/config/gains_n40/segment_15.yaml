/arm/segment_15:
  ros__parameters:
    format_version: 2
    segment_index: 15
    n_segments: 40
    k_w: [-10.0, -10.0, -10.0]
    k_v: [0.3815007891954294, -9.929137592846692, -0.08647600684455688]
    k_w_left_lost: [0.0, -10.0, -10.0]
    k_v_left_lost: [0.0, -9.929137592846692, -0.08647600684455688]
    k_w_right_lost: [-10.0, -10.0, 0.0]
    k_v_right_lost: [0.3815007891954294, -9.929137592846692, 0.0]
    k_w_both_lost: [0.0, -10.0, 0.0]
    k_v_both_lost: [0.0, -10.0, 0.0]
    control_rate_hz: 100.0
    bc: paper
    method: fault_tolerant
    gamma_objective: 0.16101967467422076
    gamma_paper_plant: 1.8019349092340653
    model_hash: sha256:86e1c756e68a5cc70de838ff7143af747844a54ae8d220e7dc186bf24d1355e4
