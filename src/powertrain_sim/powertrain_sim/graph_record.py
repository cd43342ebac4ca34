"""``run_graph --record DIR``: a graph with a ``bag_recorder`` node added (issue 12, section 1).

The recorder (``backlash_estimator``'s ``bag_recorder``) records ``topics`` (default: the graph
topics, :data:`backlash_common.bag_topics.GRAPH_TOPICS`) into the bag ``DIR``; it runs on
simulated time when the graph does (a node with ``use_sim_time``: lockstep), so the bag's stamps
are the drive's. The plant (a node with a ``wait_topics`` parameter) also waits for the recorder's
``recorder/ready`` subscription, which the recorder makes once it has matched a publisher on every
topic the graph's nodes publish (:data:`PUBLISHES`), so a lockstep bag holds the drive from its first
message. The recorder is one more subscriber of every recorded topic: the start gates count it
(:func:`count_extra_subscriber`), else it could stand in for a node DDS has not matched yet.
"""
from __future__ import annotations

import copy
from pathlib import Path
from typing import Sequence

from backlash_common.bag import STORAGES
from backlash_common.bag_topics import GRAPH_TOPICS, READY_TOPIC

from .graph import GraphError, GraphSpec, NodeSpec

__all__ = ['add_recorder', 'count_extra_subscriber', 'published_topics', 'PUBLISHES', 'GATED', 'RECORDER']

RECORDER = 'bag_recorder'

#: executable -> the recorded topics its node publishes ({sensor}: the node's ``sensor`` parameter)
PUBLISHES = {
    'plant': ('powertrain/engine/pulses', 'powertrain/wheel/pulses', 'powertrain/engine/torque', 'sim/truth'),
    'scenario': ('powertrain/torque_request', 'driver/pedal'),
    'pulse_prefilter': ('estimation/{sensor}/angle',),
    'size_estimator': ('estimation/backlash/size',),
    'state_estimator': ('estimation/powertrain/state',),
    'arbiter': ('powertrain/torque_request', 'control/status'),
    'can_bridge': ('powertrain/engine/pulses', 'powertrain/wheel/pulses', 'powertrain/engine/torque',
                   'driver/pedal'),
}


#: executable -> the output its ``wait_subscribers`` gate counts (backlash_common.match_gate)
GATED = {
    'scenario': '{output}',
    'pulse_prefilter': 'estimation/{sensor}/angle',
    'size_estimator': 'estimation/backlash/size',
    'state_estimator': 'estimation/powertrain/state',
    'arbiter': 'powertrain/torque_request',
}
_SCENARIO_OUTPUT = {'torque': 'powertrain/torque_request', 'pedal': 'driver/pedal'}


def count_extra_subscriber(spec: GraphSpec, topics: Sequence[str]) -> None:
    """One more subscriber of ``topics`` (a recorder): raise the start gates that count them, in place.

    The ``wait_subscribers`` of each node whose gated output (:data:`GATED`) is in ``topics`` (when the
    graph file sets it above 0), and the plant's ``wait_topics`` entries ``topic[:N]`` of those topics.
    """
    wanted = set(t.lstrip('/') for t in topics)
    for node in spec.nodes:
        p = node.parameters
        out = GATED.get(node.executable)
        if out is not None and int(p.get('wait_subscribers', 0) or 0) > 0:
            out = out.format(sensor=p.get('sensor', 'engine'),
                             output=_SCENARIO_OUTPUT.get(str(p.get('output', 'torque')), ''))
            if out in wanted:
                p['wait_subscribers'] = int(p['wait_subscribers']) + 1
        if 'wait_topics' in p:
            entries = []
            for e in p['wait_topics']:
                topic, _, n = str(e).partition(':')
                if topic.lstrip('/') in wanted:
                    e = f'{topic}:{(int(n) if n.isdigit() else 1) + 1}'
                entries.append(e)
            p['wait_topics'] = entries


def published_topics(spec: GraphSpec, recorded: Sequence[str] = ()) -> list:
    """The topics the nodes of ``spec`` publish that the recorder records (``recorded``; empty: the graph
    topics), in a stable order."""
    wanted = set(t.lstrip('/') for t in recorded) or set(GRAPH_TOPICS)
    out = []
    for node in spec.nodes:
        sensor = str(node.parameters.get('sensor', 'engine'))
        for t in PUBLISHES.get(node.executable, ()):
            t = t.format(sensor=sensor)
            if t in wanted and t not in out:
                out.append(t)
    return out


def _sim_time(spec: GraphSpec) -> bool:
    return any(bool(n.parameters.get('use_sim_time')) for n in spec.nodes)


def add_recorder(spec: GraphSpec, out: Path, topics: Sequence[str] = (), storage: str = 'mcap',
                 flush_period: float = 2.0) -> GraphSpec:
    """A copy of ``spec`` with a ``bag_recorder`` node recording into ``out``.

    Raises
    ------
    GraphError
        ``out`` exists already (a bag is never overwritten), the storage is unknown, or the graph has a
        node of that name already.
    """
    out = Path(out).resolve()
    if out.exists():
        raise GraphError(f'--record {out}: exists already (a bag is never overwritten; choose a new folder)')
    if storage not in STORAGES:
        raise GraphError(f'--storage {storage!r}: not one of {", ".join(STORAGES)}')
    if any(n.name == RECORDER for n in spec.nodes):
        raise GraphError(f'{spec.source}: has a node named {RECORDER!r} already')
    unknown = [t for t in topics if t.lstrip('/') not in GRAPH_TOPICS and not t.startswith('/')]
    params = {'out': str(out), 'storage': storage, 'topics': list(topics) or [''],
              'flush_period': float(flush_period), 'discover': bool(unknown),
              'wait_publishers': published_topics(spec, topics) or ['']}
    if _sim_time(spec):
        params['use_sim_time'] = True
    new = copy.deepcopy(spec)
    count_extra_subscriber(new, list(topics) or GRAPH_TOPICS)
    new.nodes.append(NodeSpec(name=RECORDER, package='backlash_estimator', executable='bag_recorder',
                              parameters=params))
    for node in new.nodes:
        if 'wait_topics' in node.parameters:
            node.parameters['wait_topics'] = list(node.parameters['wait_topics']) + [READY_TOPIC]
    return new
