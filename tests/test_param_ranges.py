"""ROS node parameters carry their ranges (and read-only flags) in their descriptors.

Every node class is created in-process on a private context (no spinning):
every numeric parameter has a ``floating_point_range`` or ``integer_range``
holding its default, rclpy refuses a set outside it (also an integer given
to a float parameter, which rclpy's own range check would let through),
read-only parameters refuse any set, and the shipped graph files' parameter
values lie inside the ranges (so every shipped node starts).
"""
from __future__ import annotations

import math

import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.context import Context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from backlash_common.ros import ParameterError  # noqa: E402
from backlash_common.vehicle import config_dir  # noqa: E402
from backlash_common.yamlio import load_yaml_file  # noqa: E402
from powertrain_sim.graph import load_graph  # noqa: E402


def _classes():
    from backlash_controller.nodes.arbiter import ArbiterNode
    from backlash_estimator.nodes.can_bridge import CanBridgeNode
    from backlash_estimator.nodes.pulse_prefilter import PulsePrefilterNode
    from backlash_estimator.nodes.size_estimator import SizeEstimatorNode
    from backlash_estimator.nodes.state_estimator import StateEstimatorNode
    from powertrain_sim.nodes.plant import PlantNode
    from powertrain_sim.nodes.recorder import Recorder
    from powertrain_sim.nodes.scenario import ScenarioNode
    return {('powertrain_sim', 'plant'): PlantNode, ('powertrain_sim', 'scenario'): ScenarioNode,
            ('powertrain_sim', 'recorder'): Recorder,
            ('backlash_estimator', 'pulse_prefilter'): PulsePrefilterNode,
            ('backlash_estimator', 'size_estimator'): SizeEstimatorNode,
            ('backlash_estimator', 'state_estimator'): StateEstimatorNode,
            ('backlash_estimator', 'can_bridge'): CanBridgeNode,
            ('backlash_controller', 'arbiter'): ArbiterNode}


@pytest.fixture(scope='module')
def ctx():
    context = Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def make(ctx):
    """make(cls, **overrides) -> node on the private context, destroyed after the test."""
    nodes = []

    def _make(cls, **overrides):
        node = cls(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        nodes.append(node)
        return node
    yield _make
    for node in nodes:
        node.destroy_node()


def _numeric(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _range_of(node, name):
    d = node.describe_parameters([name])[0]
    r = d.floating_point_range or d.integer_range
    return (r[0].from_value, r[0].to_value) if r else None, d


@pytest.mark.parametrize('key,overrides', [
    (('powertrain_sim', 'plant'), {}), (('powertrain_sim', 'scenario'), {}),
    (('powertrain_sim', 'recorder'), {}),
    (('backlash_estimator', 'pulse_prefilter'), {}),
    (('backlash_estimator', 'pulse_prefilter'), {'sensor': 'wheel'}),
    (('backlash_estimator', 'size_estimator'), {}), (('backlash_estimator', 'state_estimator'), {}),
    (('backlash_controller', 'arbiter'), {})])
def test_every_node_starts_and_every_number_has_its_range(make, key, overrides):
    node = make(_classes()[key], **overrides)
    numeric = [n for n, p in node._parameters.items() if _numeric(p.value)]
    if key[1] != 'recorder':
        assert numeric, key
    for name in numeric:
        rng, desc = _range_of(node, name)
        assert rng is not None, f'{key[1]}: parameter {name!r} has no range in its descriptor'
        lo, hi = rng
        value = node.get_parameter(name).value
        assert lo <= value <= hi, (name, value, rng)
        assert desc.description, name
        assert 'within [' in desc.additional_constraints, (name, desc.additional_constraints)


def test_plant_true_alpha_range_and_read_only(make):
    from powertrain_sim.nodes.plant import PlantNode
    node = make(PlantNode)
    rng, desc = _range_of(node, 'true_alpha')
    assert rng == (-1.0, 0.5) and desc.read_only
    for value in (1e300, 0.03):     # out of range, and in range: read-only refuses both
        res = node.set_parameters([Parameter('true_alpha', value=value)])[0]
        assert not res.successful, value
        assert 'read-only' in res.reason
    assert node.get_parameter('true_alpha').value == -1.0
    for name in ('vehicle_file', 'step', 'control_period', 'seed', 'mode'):
        assert node.describe_parameters([name])[0].read_only, name


def test_plant_true_alpha_override_outside_range_refused_at_start(ctx):
    from powertrain_sim.nodes.plant import PlantNode
    with pytest.raises(ParameterError, match="'true_alpha'"):
        PlantNode(context=ctx, parameter_overrides=[Parameter('true_alpha', value=1e300)])
    # an integer for the float parameter bypasses rclpy's double range check: refused by the node
    with pytest.raises(ParameterError, match=r"'true_alpha'.*within \[-1, 0.5\]"):
        PlantNode(context=ctx, parameter_overrides=[Parameter('true_alpha', value=10 ** 12)])


@pytest.mark.parametrize('key,name,good', [
    (('powertrain_sim', 'plant'), 'lockstep_timeout', 5.0),
    (('backlash_estimator', 'pulse_prefilter'), 'stale_after', 1.0),
    (('backlash_estimator', 'state_estimator'), 'stale_after', 1.0),
    (('backlash_estimator', 'size_estimator'), 'stale_after', 1.0),
    (('backlash_controller', 'arbiter'), 'size_timeout', 0.02),
])
def test_set_outside_range_refused(make, key, name, good):
    node = make(_classes()[key])
    before = node.get_parameter(name).value
    (lo, hi), desc = _range_of(node, name)
    assert not desc.read_only
    for bad in (1e300, -1e300, math.nan, math.inf, 10 ** 12, hi * 2 + 1):
        res = node.set_parameters([Parameter(name, value=bad)])[0]
        assert not res.successful, (name, bad)
        assert name in res.reason, res.reason
        assert node.get_parameter(name).value == before
    # inside the range but failing the node's own check (> 0)
    res = node.set_parameters([Parameter(name, value=0.0)])[0]
    assert not res.successful and '> 0' in res.reason, res.reason
    res = node.set_parameters([Parameter(name, value=good)])[0]
    assert res.successful, res.reason
    assert node.get_parameter(name).value == good


@pytest.mark.parametrize('key,name,bad', [
    (('backlash_estimator', 'size_estimator'), 'size.rate', 1e300),
    (('backlash_estimator', 'state_estimator'), 'state.q_t_m', 1e300),
    (('backlash_estimator', 'size_estimator'), 'initial_alpha', 1e300),
    (('backlash_estimator', 'pulse_prefilter'), 'prefilter.engine.q_jerk', 1e300),
    (('backlash_estimator', 'pulse_prefilter'), 'max_lost_edges', 10 ** 9),
    (('backlash_controller', 'arbiter'), 'rate', 1e300),
    (('backlash_controller', 'arbiter'), 'min_traverses', -1),
    (('powertrain_sim', 'scenario'), 'seconds', 1e300),
    (('powertrain_sim', 'plant'), 'step', 1e300),
])
def test_override_outside_range_stops_the_node(ctx, key, name, bad):
    with pytest.raises(ParameterError, match=repr(name)):
        _classes()[key](context=ctx, parameter_overrides=[Parameter(name, value=bad)])


def test_scenario_node_refuses_a_drive_no_engine_turns(ctx):
    """Inside every range, but a tip-in held for 60 s plans 93 m/s (32 000 rpm in first gear)."""
    with pytest.raises(ParameterError, match=r'scenario, seconds, t0: scenario tip_in for 60 s.*at most 11\.4 s'):
        _classes()[('powertrain_sim', 'scenario')](context=ctx, parameter_overrides=[Parameter('seconds', value=60.0)])


def test_estimator_tuning_ranges_come_from_param_spec(make):
    from backlash_estimator.nodes.size_estimator import SizeEstimatorNode
    from backlash_estimator.size_estimator import SizeParams
    node = make(SizeEstimatorNode)
    for field, spec in SizeParams.SPEC.items():
        rng, desc = _range_of(node, f'size.{field}')
        assert rng == (spec.lo, spec.hi), field
        assert desc.read_only, field
    res = node.set_parameters([Parameter('size.rate', value=200.0)])[0]
    assert not res.successful and 'read-only' in res.reason


def _flatten(prefix: str, data: dict, out: dict) -> dict:
    for key, value in data.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            _flatten(name + '.', value, out)
        else:
            out[name] = value
    return out


def _graph_nodes():
    for path in sorted((config_dir() / 'graphs').glob('*.yaml')):
        for node in load_graph(path).nodes:
            yield pytest.param(path.name, node, id=f'{path.stem}-{node.name}')


@pytest.mark.parametrize('graph,spec', list(_graph_nodes()))
def test_shipped_graph_parameters_inside_ranges(make, graph, spec):
    """Each node of each shipped graph starts with its parameter files and inline values."""
    cls = _classes()[(spec.package, spec.executable)]
    values: dict = {}
    for f in spec.params:
        data = load_yaml_file(f) or {}
        for section in data.values():
            _flatten('', (section or {}).get('ros__parameters', {}), values)
    values.update(spec.parameters)
    # the names this node declares (a prefilter's depend on its sensor); a parameter file
    # holds other nodes' parameters too, which ROS ignores for this one
    probe = make(cls, **{k: v for k, v in values.items() if k == 'sensor'})
    known = set(probe._parameters)
    overrides = {k: v for k, v in values.items() if k in known}
    node = make(cls, **overrides)
    for name, value in overrides.items():
        if _numeric(value):
            rng, _ = _range_of(node, name)
            assert rng is not None and rng[0] <= value <= rng[1], (graph, spec.name, name, value, rng)
