# Parameters of hand_composed (python -m handtrack_ros.nodes.composed --ros-args
# --params-file config/hand_composed.yaml -r __ns:=/hand). See docs/nodes.md.
/**/hand_composed:
  ros__parameters:
    port: /dev/ttyUSB0
    baud: 921600
    calibration_file: ''
    acc_range_g: 16.0
    gyr_range_dps: 2000.0
    mag_range_ut: 1300.0
    # 0 = measure from the device timestamps of the first warmup_frames frames
    rate: 0.0
    mag_rate: 0.0
    warmup_frames: 20
    subject_file: ''
    method: M2
    # run M3's heading corrector while another method is on, so that a switch to M3
    # keeps the M3 history (true) or starts M3 at the switch (false; docs/nodes.md) (read-only)
    m3_standby: false
    initial_pose.duration: 3.0
    initial_pose.gyr_threshold: 0.25
    initial_pose.acc_threshold: 1.5
    initial_pose.neutral_threshold: 0.6
    initial_pose.neutral_check: true
    marker_rate: 30.0
    # the viewer's copy view/fingertips, view/joint_states, Hz by sample stamp; 0 = off
    # (read-only; docs/viewer.md)
    view_rate: 30.0
    publish_tf: false
    tf_rate: 30.0
    publish_joint_states: true
    reconnect_interval: 1.0
    diagnostics_period: 1.0
    realtime_priority: 0
    # output contract (as hand_solver; the deadline follows `rate` when it is set)
    nominal_rate: 100.0
    deadline_periods: 2.0
    liveliness_lease: 1.0
    output_depth: 5
    max_latency: 0.03
    record_file: ''
    # put in front of every frame id published (e.g. left/ for a second hand) (read-only)
    frame_prefix: ''
