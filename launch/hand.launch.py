"""The three-process chain of one hand: imu_driver -> segment_fusion -> hand_solver.

    ros2 launch handtrack_ros hand.launch.py port:=/dev/ttyUSB0 method:=M2
    ros2 launch handtrack_ros hand.launch.py namespace:=left port:=/dev/ttyUSB1 \\
        record:=/data/session1.htcap

Every node runs in ``namespace`` and reads ``params_file`` (default: the installed
config/hand.yaml, whose ``/**`` section every node accepts); ``port``, ``method`` and
``record`` override the file. Not run on the development machine (launch_ros is not on
PyPI): test/test_launch.py checks what it starts against the installed package.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def _text(name: str) -> ParameterValue:
    """A launch argument passed on as a string parameter (also when it is empty)."""
    return ParameterValue(LaunchConfiguration(name), value_type=str)


def generate_launch_description():
    ns = LaunchConfiguration('namespace')
    params = LaunchConfiguration('params_file')
    args = [
        DeclareLaunchArgument('namespace', default_value='hand',
                              description='namespace of every node of this hand'),
        DeclareLaunchArgument('port', default_value='/dev/ttyUSB0',
                              description='serial device of the base unit (or replay:PATH)'),
        DeclareLaunchArgument('method', default_value='M2',
                              description='tracking method B | M1 | M2 | M3'),
        DeclareLaunchArgument('params_file', default_value=PathJoinSubstitution(
            [FindPackageShare('handtrack_ros'), 'config', 'hand.yaml']),
            description='parameter file of the chain'),
        DeclareLaunchArgument('frame_prefix', default_value='',
                              description='put in front of every frame id (e.g. left/)'),
        DeclareLaunchArgument('record', default_value='',
                              description='raw capture (.htcap) of every byte read; empty: off'),
    ]
    nodes = [
        Node(package='handtrack_ros', executable='imu_driver', name='imu_driver',
             namespace=ns, output='screen',
             parameters=[params, {'port': _text('port'), 'record_file': _text('record'),
                                  'frame_prefix': _text('frame_prefix')}]),
        Node(package='handtrack_ros', executable='segment_fusion', name='segment_fusion',
             namespace=ns, output='screen',
             parameters=[params, {'frame_prefix': _text('frame_prefix')}]),
        Node(package='handtrack_ros', executable='hand_solver', name='hand_solver',
             namespace=ns, output='screen',
             parameters=[params, {'method': _text('method'),
                                  'frame_prefix': _text('frame_prefix')}]),
    ]
    return LaunchDescription(args + nodes)
