/arm/segment_26:
  ros__parameters:
    format_version: 2
    segment_index: 26
    n_segments: 40
    k_w: [10.0, -4.080250052902492, -10.0]
    k_v: [3.3813273833203517, -9.7430013216447, 2.8186985345388584]
    k_w_left_lost: [0.0, -4.080250052902492, -10.0]
    k_v_left_lost: [0.0, -9.7430013216447, 2.8186985345388584]
    k_w_right_lost: [10.0, -4.080250052902492, 0.0]
    k_v_right_lost: [3.3813273833203517, -9.7430013216447, 0.0]
    k_w_both_lost: [0.0, -6.08178113320495, 0.0]
    k_v_both_lost: [0.0, -10.0, 0.0]
    control_rate_hz: 100.0
    bc: clamped
    method: fault_tolerant
    gamma_objective: 0.18247133770930624
    gamma_paper_plant: 2.4139218353595413
    model_hash: sha256:a98f8bc4c4c0a798acdb2dfa276c8ab16518f9d8adecfd41ae3a7d1f18c7d1aa
