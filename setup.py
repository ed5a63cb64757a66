"""ament_python package setup for handtrack_ros (also pip-installable without ROS)."""
from glob import glob

from setuptools import Extension, find_packages, setup

package_name = 'handtrack_ros'

ROS = ['ros-jazzy-rclpy[fastrtps]==7.1.6', 'ros-jazzy-common-interfaces==5.3.6']
# the clinician's view (hand_viewer, handtrack-view): viser serves its own web client
# (offline); the view relies on its client's URL options and panel layout: one version
VIEW = ['viser==1.1.1', 'yourdfpy>=0.0.60']

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml', 'LICENSE']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/msg_defs', glob('msg_defs/*.msg')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/urdf', glob('urdf/*.urdf')),
    ],
    python_requires='>=3.10',
    install_requires=[
        'setuptools',
        'numpy>=1.24',
        'scipy>=1.10',
        'vqf==2.1.2',
        # public API only (test/test_rosbags_public_api.py); the bag tests pass with 0.11.0
        # and 0.11.9 (docs/bags.md)
        'rosbags>=0.11.0,<0.12',
        'pyserial==3.5',
        'PyYAML>=6.0',
    ],
    extras_require={
        'ros': ROS,
        'plots': ['matplotlib>=3.7'],
        'view': VIEW,
        # playwright drives Debian's chromium (/usr/bin/chromium) in the browser tests
        # mcap: an independent reader of the MCAP files the package writes (tests only)
        'test': ['pytest>=8', 'matplotlib>=3.7', 'colcon-common-extensions==0.3.0', 'mcap>=1.1',
                 'pillow>=9', 'playwright>=1.49'] + VIEW,
    },
    # compiled per-frame kernels (C, Python headers only); optional: without a compiler the
    # package installs and runs its pure-Python path (handtrack_ros.core.compiled)
    ext_modules=[Extension('handtrack_ros.core._fastframe', ['handtrack_ros/core/_fastframe.c'],
                           extra_compile_args=['-O3', '-ffp-contract=off'], optional=True)],
    zip_safe=False,
    maintainer='handtrack_ros developers',
    maintainer_email='handtrack@example.org',
    description='IMU-based real-time hand motion tracking for closed-loop FES (ROS 2 Jazzy)',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            # ROS nodes (ros2 run handtrack_ros <name>)
            'imu_driver = handtrack_ros.nodes.driver_node:main',
            'segment_fusion = handtrack_ros.nodes.fusion_node:main',
            'hand_solver = handtrack_ros.nodes.solver_node:main',
            'hand_composed = handtrack_ros.nodes.composed:main',
            'virtual_device = handtrack_ros.nodes.virtual_device:main',
            'bag_play = handtrack_ros.nodes.bag_play:main',
            'bag_record = handtrack_ros.nodes.bag_record:main',
            'hand_viewer = handtrack_ros.nodes.viewer:main',
            # tools
            'handtrack-demo = handtrack_ros.tools.demo:main',
            'handtrack-evaluate = handtrack_ros.tools.evaluate:main',
            'handtrack-simulate = handtrack_ros.tools.simulate:main',
            'handtrack-broad = handtrack_ros.tools.broad_report:main',
            'handtrack-bench-core = handtrack_ros.tools.bench_core:main',
            'handtrack-bench-live = handtrack_ros.tools.bench_live:main',
            'handtrack-bench-hotpath = handtrack_ros.tools.bench_hotpath:main',
            'handtrack-bench-separate = handtrack_ros.tools.bench_separate:main',
            'handtrack-m3-study = handtrack_ros.tools.m3_study:main',
            'handtrack-chain = handtrack_ros.tools.chain_run:main',
            'handtrack-urdf = handtrack_ros.tools.urdf:main',
            'handtrack-soak = handtrack_ros.tools.soak:main',
            'handtrack-fuzz = handtrack_ros.tools.fuzz_protocol:main',
            'handtrack-view = handtrack_ros.tools.view:main',
            'handtrack-bench-view = handtrack_ros.tools.bench_view:main',
            'handtrack-capture = handtrack_ros.tools.capture:main',
            'handtrack-bench-capture = handtrack_ros.tools.bench_capture:main',
        ],
    },
)
