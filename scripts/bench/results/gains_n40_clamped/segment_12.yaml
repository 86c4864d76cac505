/arm/segment_12:
  ros__parameters:
    format_version: 2
    segment_index: 12
    n_segments: 40
    k_w: [-10.0, -10.0, -10.0]
    k_v: [-1.6246490764651687, -9.99286049301677, 1.631397608248975]
    k_w_left_lost: [0.0, -10.0, -10.0]
    k_v_left_lost: [0.0, -9.99286049301677, 1.631397608248975]
    k_w_right_lost: [-10.0, -10.0, 0.0]
    k_v_right_lost: [-1.6246490764651687, -9.99286049301677, 0.0]
    k_w_both_lost: [0.0, 10.0, 0.0]
    k_v_both_lost: [0.0, -10.0, 0.0]
    control_rate_hz: 100.0
    bc: clamped
    method: fault_tolerant
    gamma_objective: 0.18247133770930624
    gamma_paper_plant: 2.4139218353595413
    model_hash: sha256:a98f8bc4c4c0a798acdb2dfa276c8ab16518f9d8adecfd41ae3a7d1f18c7d1aa
