/arm/segment_12:
  ros__parameters:
    format_version: 2
    segment_index: 12
    n_segments: 20
    k_w: [-5.738774772887248, -8.283189827396178, -0.4669938375527114]
    k_v: [2.5494065330846474, -9.32740768394075, -0.55640503946865]
    k_w_left_lost: [0.0, -8.283189827396178, -0.4669938375527114]
    k_v_left_lost: [0.0, -9.32740768394075, -0.55640503946865]
    k_w_right_lost: [-5.738774772887248, -8.283189827396178, 0.0]
    k_v_right_lost: [2.5494065330846474, -9.32740768394075, 0.0]
    k_w_both_lost: [0.0, 9.999999999999998, 0.0]
    k_v_both_lost: [0.0, -10.0, 0.0]
    control_rate_hz: 100.0
    bc: clamped
    method: fault_tolerant
    gamma_objective: 0.5808733750265999
    gamma_paper_plant: 8.41667631010234
    model_hash: sha256:334e875038f7eb51c57b92f669bc4a93fa82adff1c1f5d1145a3b163b0ceafdc
