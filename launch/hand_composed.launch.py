"""Driver, fusion and solver of one hand in one process (hand_composed, up to 1 kHz).

    ros2 launch handtrack_ros hand_composed.launch.py port:=/dev/ttyUSB0 method:=M3 \\
        record:=/data/session1.htcap

Arguments as hand.launch.py. Not run on the development machine (launch_ros is not on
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
    args = [
        DeclareLaunchArgument('namespace', default_value='hand',
                              description='namespace of the node'),
        DeclareLaunchArgument('port', default_value='/dev/ttyUSB0',
                              description='serial device of the base unit (or replay:PATH)'),
        DeclareLaunchArgument('method', default_value='M2',
                              description='tracking method B | M1 | M2 | M3'),
        DeclareLaunchArgument('params_file', default_value=PathJoinSubstitution(
            [FindPackageShare('handtrack_ros'), 'config', 'hand.yaml']),
            description='parameter file'),
        DeclareLaunchArgument('frame_prefix', default_value='',
                              description='put in front of every frame id (e.g. left/)'),
        DeclareLaunchArgument('record', default_value='',
                              description='raw capture (.htcap) of every byte read; empty: off'),
    ]
    node = Node(package='handtrack_ros', executable='hand_composed', name='hand_composed',
                namespace=LaunchConfiguration('namespace'), output='screen',
                parameters=[LaunchConfiguration('params_file'),
                            {'port': _text('port'),
                             'method': _text('method'),
                             'record_file': _text('record'),
                             'frame_prefix': _text('frame_prefix')}])
    return LaunchDescription(args + [node])
