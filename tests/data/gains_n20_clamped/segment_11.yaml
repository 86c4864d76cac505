/arm/segment_11:
  ros__parameters:
    format_version: 2
    segment_index: 11
    n_segments: 20
    k_w: [-10.0, -10.0, -10.0]
    k_v: [2.4756313559862733, -8.550058047554463, -4.172370234917557]
    k_w_left_lost: [0.0, -10.0, -10.0]
    k_v_left_lost: [0.0, -8.550058047554463, -4.172370234917557]
    k_w_right_lost: [-10.0, -10.0, 0.0]
    k_v_right_lost: [2.4756313559862733, -8.550058047554463, 0.0]
    k_w_both_lost: [0.0, -6.720783400850882, 0.0]
    k_v_both_lost: [0.0, -9.524970824280041, 0.0]
    control_rate_hz: 100.0
    bc: clamped
    method: fault_tolerant
    gamma_objective: 0.5808733750265999
    gamma_paper_plant: 8.41667631010234
    model_hash: sha256:334e875038f7eb51c57b92f669bc4a93fa82adff1c1f5d1145a3b163b0ceafdc
