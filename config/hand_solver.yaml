# Parameters of hand_solver (python -m handtrack_ros.nodes.solver_node --ros-args
# --params-file config/hand_solver.yaml -r __ns:=/hand). See docs/nodes.md.
/**/hand_solver:
  ros__parameters:
    # B | M1 | M2 | M3 (every key of handtrack_ros.core.pipeline.METHODS); changeable while running
    method: M2
    # subject YAML; '' = the embedded default subject (read-only)
    subject_file: ''
    # skeleton marker rate, Hz; 0 = off (read-only)
    marker_rate: 30.0
    # the viewer's copy view/fingertips, view/joint_states, Hz by sample stamp; 0 = off
    # (read-only; docs/viewer.md)
    view_rate: 30.0
    # segment poses on /tf (needs tf2_msgs; or robot_state_publisher + URDF), at tf_rate Hz
    # (0 = every frame) (read-only; docs/robot_model.md)
    publish_tf: false
    tf_rate: 30.0
    # orientation frames kept to serve a late initial-pose event (read-only)
    buffer_frames: 200
    # /diagnostics interval, s (read-only)
    diagnostics_period: 1.0
    # output contract of fingertips / joint_states (read-only; docs/interface.md):
    # QoS deadline offered = deadline_periods / nominal_rate (0 periods: none offered)
    nominal_rate: 100.0
    deadline_periods: 2.0
    # automatic liveliness lease, s (0: infinite)
    liveliness_lease: 1.0
    # keep-last depth (the controller wants the freshest sample)
    output_depth: 5
    # diagnostics WARN when a sample is older than this at publication, s
    max_latency: 0.03
    # put in front of every frame id published (e.g. left/ for a second hand) (read-only)
    frame_prefix: ''
