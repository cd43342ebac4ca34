"""Launch a node graph described by a graph file (config/graphs/*.yaml).

    ros2 launch powertrain_sim graph.launch.py graph:=sim_open_loop.yaml

Reads the same file as the pip-only runner (python -m
powertrain_sim.run_graph --config FILE), so both start the same nodes with
the same parameter files, inline parameters and remappings. The graph file
and the parameter files are looked up in share/backlash_common/config.

Like the runner, the launch ends the whole graph as soon as one node exits
(the plant exits at the end of its ``duration``): every node's ``on_exit`` is
a Shutdown action whose reason names the node -- except a node with
``respawn: true`` in the graph file, which gets ``Node(respawn=True,
respawn_delay=...)`` instead and is restarted when it exits. A node with a ``priority`` in
the graph file runs under ``chrt -r PRIORITY`` (SCHED_RR), as with the
runner (the launch needs the permission: root or CAP_SYS_NICE).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from powertrain_sim.graph import chrt_prefix, load_graph


def _nodes(context, *args, **kwargs):
    spec = load_graph(LaunchConfiguration('graph').perform(context))
    namespace = LaunchConfiguration('namespace').perform(context) or spec.namespace
    actions = []
    for node in spec.nodes:
        params = [str(p) for p in node.params]
        if node.parameters:
            params.append(dict(node.parameters))
        extra = {'prefix': ' '.join(chrt_prefix(node.priority))} if node.priority else {}
        if node.respawn:
            # restarted when it exits (as by run_graph): no Shutdown, which would fire at every exit
            extra.update(respawn=True, respawn_delay=node.respawn_delay)
        else:
            # as run_graph does: one node exiting ends the whole graph
            extra['on_exit'] = Shutdown(reason=f'node {node.name!r} exited')
        actions.append(Node(
            package=node.package, executable=node.executable, name=node.name,
            namespace=namespace or None, parameters=params,
            remappings=list(node.remap.items()), output='screen', emulate_tty=True, **extra))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('graph', default_value='sim_open_loop.yaml',
                              description='graph file in share/backlash_common/config/graphs'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace for every node (overrides the file)'),
        OpaqueFunction(function=_nodes),
    ])
