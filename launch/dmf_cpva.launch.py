"""The live pipeline on a full ROS 2 install: simulator, order tracker and recorder.

    ros2 launch dmf_cpva_ros dmf_cpva.launch.py profile:=runup damper:=bifilar record:=true
    ros2 launch dmf_cpva_ros dmf_cpva.launch.py namespace:=car1     # /car1/dmf/speeds, ...

Each node reads its parameters file from the package's share/config/params/ (the files the
launch-free tests use), then the launch arguments on top.  Launch is not available on the
development machines of this project (PyPI wheels only); test/test_ros_conventions.py checks
that every executable, parameters file and parameter named here exists.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def params_file(node):
    share = get_package_share_directory('dmf_cpva_ros')
    return os.path.join(share, 'config', 'params', f'{node}.yaml')


def generate_launch_description():
    profile = LaunchConfiguration('profile')
    damper = LaunchConfiguration('damper')
    ns = LaunchConfiguration('namespace')
    # the tracker's closing report: the paper's table of an idle or run-up profile; steady
    # and command have none (report:=steady was refused by the tracker, which then exited)
    report = PythonExpression(['"', profile, '" if "', profile,
                               '" in ("idle", "runup") else "auto"'])
    return LaunchDescription([
        DeclareLaunchArgument('profile', default_value='runup',
                              description='idle | runup | steady | command'),
        DeclareLaunchArgument('damper', default_value='bifilar',
                              description="the paper's column in the report"),
        DeclareLaunchArgument('rate', default_value='1.0', description='real-time factor'),
        DeclareLaunchArgument('record', default_value='false', description='record a bag'),
        DeclareLaunchArgument('bag', default_value='dmf_run', description='bag directory'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the three nodes and their stream '
                                          'topics (car1: /car1/dmf/speeds, ...)'),
        Node(package='dmf_cpva_ros', executable='powertrain_sim', name='powertrain_sim',
             namespace=ns,
             output='screen',
             parameters=[params_file('powertrain_sim'),
                         {'profile': profile, 'rate': LaunchConfiguration('rate'),
                          # the tracker, and the recorder when there is one: a recording
                          # holds every topic from the first batch
                          'wait_for': PythonExpression(
                              ['2 if "', LaunchConfiguration('record'), '".lower() == "true" '
                               'else 1'])}]),
        Node(package='dmf_cpva_ros', executable='order_tracker', name='order_tracker',
             namespace=ns,
             output='screen',
             parameters=[params_file('order_tracker'),
                         {'damper': damper, 'report': report, 'exit_at_end': True}]),
        Node(package='dmf_cpva_ros', executable='bag_recorder', name='bag_recorder',
             namespace=ns,
             output='screen', condition=IfCondition(LaunchConfiguration('record')),
             parameters=[params_file('bag_recorder'),
                         {'output': LaunchConfiguration('bag'), 'exit_at_end': True,
                          'use_sim_time': True}]),
    ])
