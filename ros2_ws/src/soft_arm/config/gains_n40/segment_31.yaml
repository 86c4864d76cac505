/arm/segment_31:
  ros__parameters:
    format_version: 1
    segment_index: 31
    n_segments: 40
    k_w: [-1.8986858951799372, -0.4066221905111916, -6.7662090308149825]
    k_v: [1.627707819044468, -8.27880256470186, 1.438762849298097]
    control_rate_hz: 100.0
    bc: paper
    method: settle
    gamma_objective: 0.16101967467422076
    gamma_paper_plant: 1.8019349092340653
    model_hash: sha256:86e1c756e68a5cc70de838ff7143af747844a54ae8d220e7dc186bf24d1355e4
