# One parameter file for the whole chain (every node accepts it):
#   ros2 launch handtrack_ros hand.launch.py params_file:=config/hand.yaml
#   python -m handtrack_ros.nodes.<node> --ros-args -r __ns:=/hand --params-file config/hand.yaml
# '/**' is read by every node: a key there that a node does not declare belongs to another
# node and is ignored by it (debug line). Keys under a node's own section ('/**/<node>')
# must be parameters of that node: a typo there stops the node with a one-line message.
# All parameters with their meaning: docs/nodes.md; one file per node: config/<node>.yaml.
/**:
  ros__parameters:
    # subject YAML ('' = the embedded default subject); segment_fusion, hand_solver and
    # hand_composed must use the same one
    subject_file: ''
    # /diagnostics interval, s
    diagnostics_period: 1.0
    # tracking method B | M1 | M2 | M3 (hand_solver, hand_composed; changeable while running)
    method: M2
    # process.* (every node, docs/nodes.md): realtime_priority 1-99 runs every thread of the
    # node under SCHED_FIFO (needs CAP_SYS_NICE or an rtprio limit for the clinic account;
    # refused: a warning and normal scheduling); gc freeze | idle | default
    process:
      realtime_priority: 0
      # Fast DDS's threads (dds.*): 0 = realtime_priority, -1 = one above (performance.md)
      dds_priority: 0
      gc: freeze
/**/imu_driver:
  ros__parameters:
    port: '/dev/ttyUSB0'
    baud: 921600
    calibration_file: ''
    expected_rate: 100.0
    record_file: ''
/**/segment_fusion:
  ros__parameters:
    rate: 100.0
    rate_from_stamps: true
/**/hand_solver:
  ros__parameters:
    nominal_rate: 100.0
    deadline_periods: 2.0
    liveliness_lease: 1.0
/**/hand_composed:
  ros__parameters:
    port: '/dev/ttyUSB0'
    baud: 921600
    calibration_file: ''
    nominal_rate: 100.0
    deadline_periods: 2.0
    liveliness_lease: 1.0
