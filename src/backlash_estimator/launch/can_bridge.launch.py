"""The ``can_bridge`` lifecycle node, configured and activated by launch events (as ros2_socketcan's bridge).

    ros2 launch backlash_estimator can_bridge.launch.py interface:=socketcan channel:=can0

Parameters from ``share/backlash_common/config/can_bridge.yaml`` (the workspace's
``config/can_bridge.yaml``), then the launch arguments ``interface`` and ``channel``. With
``auto_configure`` (default true) the launch sends the configure transition when the process
has started, and with ``auto_activate`` (default true) the activate transition once the node is
inactive; otherwise drive it with ``ros2 lifecycle set /can_bridge configure|activate``. The
pip-only runner, which cannot call lifecycle services, sets the node's ``autostart`` instead.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessStart
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import LifecycleNode
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.substitutions import FindPackageShare
from lifecycle_msgs.msg import Transition


def generate_launch_description():
    params = PathJoinSubstitution([FindPackageShare('backlash_common'), 'config', 'can_bridge.yaml'])
    bridge = LifecycleNode(
        package='backlash_estimator', executable='can_bridge', name='can_bridge', namespace='',
        parameters=[params, {'interface': LaunchConfiguration('interface'),
                             'channel': LaunchConfiguration('channel')}],
        output='screen', emulate_tty=True)
    configure = RegisterEventHandler(
        event_handler=OnProcessStart(target_action=bridge, on_start=[EmitEvent(event=ChangeState(
            lifecycle_node_matcher=matches_action(bridge), transition_id=Transition.TRANSITION_CONFIGURE))]),
        condition=IfCondition(LaunchConfiguration('auto_configure')))
    activate = RegisterEventHandler(
        event_handler=OnStateTransition(
            target_lifecycle_node=bridge, start_state='configuring', goal_state='inactive',
            entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(bridge),
                                                  transition_id=Transition.TRANSITION_ACTIVATE))]),
        condition=IfCondition(LaunchConfiguration('auto_activate')))
    return LaunchDescription([
        DeclareLaunchArgument('interface', default_value='virtual',
                              description="python-can interface: virtual, socketcan, remote, ..."),
        DeclareLaunchArgument('channel', default_value='vcan0',
                              description="bus channel: vcan0, can0, ws://127.0.0.1:54701/ (remote)"),
        DeclareLaunchArgument('auto_configure', default_value='true',
                              description='send the configure transition once the process started'),
        DeclareLaunchArgument('auto_activate', default_value='true',
                              description='send the activate transition once the node is inactive'),
        bridge, configure, activate,
    ])
