# Parameters of segment_fusion (python -m handtrack_ros.nodes.fusion_node --ros-args
# --params-file config/segment_fusion.yaml -r __ns:=/hand). Keyed by the node name; a
# remapped name (-r __node:=...) needs its own key; /**/ matches any namespace. See docs/nodes.md.
/**/segment_fusion:
  ros__parameters:
    # sample rate hint, Hz (VQF sample time when rate_from_stamps is false) (read-only)
    rate: 100.0
    # measure the rate from the median stamp interval of the first warmup_frames (read-only)
    rate_from_stamps: true
    warmup_frames: 20
    # magnetometer rate, Hz; 0 = measure from the stamps (read-only)
    mag_rate: 0.0
    # subject YAML; '' = the embedded default subject (read-only)
    subject_file: ''
    # initial pose (Section 2.4.2) (read-only)
    initial_pose.duration: 3.0
    initial_pose.gyr_threshold: 0.25
    initial_pose.acc_threshold: 1.5
    initial_pose.neutral_threshold: 0.6
    initial_pose.neutral_check: true
    # run M3's heading corrector (segment_orientations_m3); false: that topic is published
    # with every segment invalid (hand_solver's M3 then invalid; docs/nodes.md) (read-only)
    m3_standby: true
    # also publish <seg>/imu/data (Imu with 9D orientation); switchable while running
    publish_imu_data: false
    # reliability of the raw IMU subscriptions: reliable | best_effort (read-only)
    sensor_qos: reliable
    # a frame is emitted incomplete after this many sample periods (read-only)
    frame_timeout: 3.0
    # a segment silent for this many sample periods is no longer waited for (read-only)
    expected_window: 3.0
    # /diagnostics interval, s (read-only)
    diagnostics_period: 1.0
    # put in front of every frame id published (e.g. left/ for a second hand) (read-only)
    frame_prefix: ''
