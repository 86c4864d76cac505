rosbag2_bagfile_information:
  version: 8
  storage_identifier: mcap
  duration:
    nanoseconds: 2390000002
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  message_count: 750
  topics_with_message_count:
  - topic_metadata:
      name: /clock
      type: rosgraph_msgs/msg/Clock
      serialization_format: cdr
      offered_qos_profiles: "- history: 1\n  depth: 10\n  reliability: 1\n  durability:
        2\n  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec:
        0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n
        \ avoid_ros_namespace_conventions: false"
      type_description_hash: RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
    message_count: 240
  - topic_metadata:
      name: /arm/segment_01/state
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles: "- history: 1\n  depth: 10\n  reliability: 1\n  durability:
        2\n  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec:
        0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n
        \ avoid_ros_namespace_conventions: false"
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 240
  - topic_metadata:
      name: /arm/segment_02/state
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles: "- history: 1\n  depth: 10\n  reliability: 1\n  durability:
        2\n  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec:
        0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n
        \ avoid_ros_namespace_conventions: false"
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 240
  - topic_metadata:
      name: /arm/run_state
      type: std_msgs/msg/String
      serialization_format: cdr
      offered_qos_profiles: "- history: 1\n  depth: 5\n  reliability: 2\n  durability:
        2\n  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec:
        0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n
        \ avoid_ros_namespace_conventions: false"
      type_description_hash: RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
    message_count: 24
  - topic_metadata:
      name: /arm/beam_marker
      type: visualization_msgs/msg/Marker
      serialization_format: cdr
      offered_qos_profiles: "- history: 1\n  depth: 10\n  reliability: 1\n  durability:
        2\n  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec:
        0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n
        \ avoid_ros_namespace_conventions: false"
      type_description_hash: RIHS01_45b13ccf791f225962bf74e746f9644518855d783a6f42ba0cc14fde2b4f3ce0
    message_count: 6
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - ref_0.mcap
  files:
  - path: ref_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000000000
    duration:
      nanoseconds: 2390000002
    message_count: 750
  custom_data:
    model_hash: sha256:0123
    run: ref
  ros_distro: jazzy
