"""The full closed loop (config/graphs/sim_closed_loop.yaml), thesis Fig. 5.1.

    ros2 launch backlash_controller closed_loop.launch.py

plant -> prefilters -> size and state estimators -> arbiter -> plant, with
the scenario node as the driver (pedal). The same graph as
``python -m powertrain_sim.run_graph --config sim_closed_loop.yaml``.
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
        launch_arguments={'graph': 'sim_closed_loop.yaml'}.items())])
