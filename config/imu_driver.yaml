# Parameters of the imu_driver node:
#   python -m handtrack_ros.nodes.driver_node --ros-args --params-file config/imu_driver.yaml
# The key is the node name in any namespace ('/**/imu_driver'): a bare 'imu_driver' key
# would only match a node in the root namespace, not the default /hand. A node renamed
# with -r __node:=NAME needs the key /**/NAME. See docs/nodes.md.
/**/imu_driver:
  ros__parameters:
    # serial device of the base unit, or replay:PATH to replay a raw capture (read-only)
    port: '/dev/ttyUSB0'
    # serial baud rate (17 IMUs at 100 Hz with magnetometer need about 330 kbit/s) (read-only)
    baud: 921600
    # calibration YAML (docs/driver.md); '' = the package's identity
    # calibration (read-only)
    calibration_file: ''
    # accelerometer full-scale range configured in the base unit, +-g (read-only)
    acc_range_g: 16.0
    # gyroscope full-scale range, +-deg/s (read-only)
    gyr_range_dps: 2000.0
    # magnetometer full-scale range, +-microtesla (read-only)
    mag_range_ut: 1300.0
    # diagonal of angular_velocity_covariance, (rad/s)^2
    angular_velocity_variance: 1.2e-05
    # diagonal of linear_acceleration_covariance, (m/s^2)^2
    linear_acceleration_variance: 0.0004
    # diagonal of magnetic_field_covariance, T^2
    magnetic_field_variance: 4e-14
    # publish <seg>/imu/mag when a frame carries a magnetometer sample
    publish_mag: true
    # nominal frame rate, Hz; diagnostics warn below 90 % of it
    expected_rate: 100.0
    # seconds between attempts to (re)open the port
    reconnect_interval: 1.0
    # serial read timeout, s (read-only)
    read_timeout: 0.05
    # length of the device-clock fit window, s (read-only)
    timesync_window: 20.0
    # device/host clock disagreement that restarts the time mapping (device restart), s (read-
    # only)
    timesync_reset_threshold: 0.5
    # known minimal transport latency subtracted from the stamps, s (read-only)
    fixed_delay: 0.0
    # period of /diagnostics, s (read-only)
    diagnostics_period: 1.0
    # history depth of the data publishers (reliable) (read-only)
    qos_depth: 20
    # if set, write every byte read to this raw capture (.htcap) for replay with
    # port:=replay:PATH (read-only)
    record_file: ''
    # put in front of every frame id published (e.g. left/ for a second hand) (read-only)
    frame_prefix: ''
