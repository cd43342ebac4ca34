"""The real-time closed loop (config/graphs/sim_closed_loop_realtime.yaml).

    ros2 launch backlash_controller closed_loop_realtime.launch.py

The full closed loop of closed_loop.launch.py run in real time (no /clock;
the plant stamps on the system clock). The same graph as
``python -m powertrain_sim.run_graph --config sim_closed_loop_realtime.yaml``.
The launch ends when the plant finishes its ``duration``: graph.launch.py
shuts the whole graph down as soon as one node exits.
"""
from launch import LaunchDescription
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare


def generate_launch_description():
    return LaunchDescription([IncludeLaunchDescription(
        PythonLaunchDescriptionSource(PathJoinSubstitution(
            [FindPackageShare('powertrain_sim'), 'launch', 'graph.launch.py'])),
        launch_arguments={'graph': 'sim_closed_loop_realtime.yaml'}.items())])
