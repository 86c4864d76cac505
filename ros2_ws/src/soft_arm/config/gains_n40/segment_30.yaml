/arm/segment_30:
  ros__parameters:
    format_version: 2
    segment_index: 30
    n_segments: 40
    k_w: [1.7751241674829177, -1.2314099446497433, -10.0]
    k_v: [2.320198385033172, -8.120523919822102, 0.9002377747494711]
    k_w_left_lost: [0.0, -1.2314099446497433, -10.0]
    k_v_left_lost: [0.0, -8.120523919822102, 0.9002377747494711]
    k_w_right_lost: [1.7751241674829177, -1.2314099446497433, 0.0]
    k_v_right_lost: [2.320198385033172, -8.120523919822102, 0.0]
    k_w_both_lost: [0.0, -2.6564699988206812, 0.0]
    k_v_both_lost: [0.0, -10.0, 0.0]
    control_rate_hz: 100.0
    bc: paper
    method: fault_tolerant
    gamma_objective: 0.16101967467422076
    gamma_paper_plant: 1.8019349092340653
    model_hash: sha256:86e1c756e68a5cc70de838ff7143af747844a54ae8d220e7dc186bf24d1355e4
