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
    # refused: a warning and normal scheduling); gc freeze | idle | default, gc_period s
    # between the passes of gc idle; cpu_affinity '' (all) or e.g. '1', '0-1'; spin batch |
    # event (the executor's loop)
    process:
      realtime_priority: 0
      # Fast DDS's threads (dds.*): 0 = realtime_priority, -1 = one above (performance.md)
      dds_priority: 0
      gc: freeze
      gc_period: 1.0
      cpu_affinity: ''
      spin: batch
    # supervisor.* (every node; docs/fault-tolerance.md): no input for no_data_warn /
    # no_data_error s is WARN / ERROR; a stage failing on every call for fail_exit_after s
    # stops the node (exit 2); port_timeout s (imu_driver, hand_composed; 0: retry for ever)
    supervisor:
      no_data_warn: 1.0
      no_data_error: 5.0
      fail_exit_after: 5.0
      port_timeout: 0.0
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
