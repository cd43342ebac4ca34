"""plant -> prefilters -> size and state estimators (config/graphs/sim_estimation.yaml).

    ros2 launch backlash_estimator estimation.launch.py

The same graph as ``python -m powertrain_sim.run_graph --config sim_estimation.yaml``.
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
        launch_arguments={'graph': 'sim_estimation.yaml'}.items())])
