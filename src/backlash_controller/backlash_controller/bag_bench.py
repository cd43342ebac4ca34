"""Bag benchmark (``results/bench/bag.json``), run by ``make bench``.

1. **Recording in real time**: the real-time closed loop (:func:`.graph_bench.measure_realtime`,
   ``sim_closed_loop_realtime.yaml``) for ``seconds`` with a ``bag_recorder`` recording every graph
   topic (``run_graph --record``): the recorder's CPU (cores, from the operating system), the
   in-vehicle nodes' CPU and the graph's real-time figures with it running, the bag's size and
   whether it holds every ECS sample of the drive.
2. **Recording in lockstep and replaying**: ``sim_estimation.yaml`` (lockstep) for ``seconds``
   with ``--record``; ``replay BAG`` on it (the Step 2 outputs; its speed against real time) and the
   nodes' message path on it (:mod:`backlash_estimator.node_path`): the largest difference to the live
   alpha_hat (target 1e-6, issue 12) and the path's speed.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from backlash_common.bag import open_bag
from backlash_common.bench import Figure, machine_info

from .graph_bench import measure_realtime

__all__ = ['bench_bag']


def _lockstep_bag(bag: Path, seconds: float, log_dir: Path) -> float:
    """Record ``seconds`` of the lockstep estimation graph into ``bag``; the wall time (s)."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    t = time.monotonic()
    res = subprocess.run([sys.executable, '-m', 'powertrain_sim.run_graph', '--config', 'sim_estimation.yaml',
                          '--set', f'plant.duration={seconds}', '--set', f'scenario.seconds={seconds}',
                          '--record', str(bag), '--quiet', '--log-dir', str(log_dir)],
                         capture_output=True, text=True, env=env, timeout=60 + 20 * seconds)
    if res.returncode != 0:
        raise RuntimeError(f'the lockstep graph with --record failed (exit code {res.returncode}): '
                           f'{res.stderr[-2000:]}')
    return time.monotonic() - t


def bench_bag(seconds: float = 60.0) -> dict:
    """Recorder cost in real time; lockstep bag -> replay and node path (see the module docstring)."""
    from backlash_common.vehicle import load_vehicle, reference_vehicle_path
    from backlash_estimator.node_path import replay_node_path
    from backlash_estimator.params import load_estimator_config
    from backlash_estimator.replay import default_params_path, replay_input
    with tempfile.TemporaryDirectory(prefix='bag_bench_') as tmp:
        tmp = Path(tmp)
        rt_bag = tmp / 'realtime_bag'
        fig, _, _, code = measure_realtime(seconds=seconds, record=rt_bag)
        if code != 0:
            raise RuntimeError(f'the real-time graph with a recorder failed (exit code {code}); the node logs '
                               f'end:\n{fig["log_tails"]}')
        rt = open_bag(rt_bag)
        rt_counts = {t: n for t, (_, n) in rt.topics.items()}
        rt_mb = sum(f.stat().st_size for f in rt_bag.iterdir()) / 1e6
        ls_bag = tmp / 'lockstep_bag'
        record_wall = _lockstep_bag(ls_bag, seconds, tmp / 'logs')
        t = time.monotonic()
        res = replay_input(ls_bag, tmp / 'replay', initial_alpha=0.0145, quiet=True, node_path=False)
        replay_wall = time.monotonic() - t
        t = time.monotonic()
        node = replay_node_path(open_bag(ls_bag), load_vehicle(reference_vehicle_path()),
                                load_estimator_config(default_params_path()), 0.0145).summary
        node_path_wall = time.monotonic() - t
    rec_cpu = fig['cpu_cores'].get('bag_recorder')
    ecs = rt_counts.get('powertrain/engine/torque', 0)
    diff = node['size']['alpha_hat_max_abs_diff_rad']
    figures = [
        Figure(f'recorder CPU in the real-time loop ({seconds:.0f} s, every graph topic)', rec_cpu, None, None,
               'cores'),
        Figure('in-vehicle nodes CPU with the recorder running', fig['cpu_cores_vehicle'], '<= 0.5',
               fig['cpu_cores_vehicle'] <= 0.5, 'cores'),
        Figure('plant lag max with the recorder running', fig['plant_lag_max_ms'], '<= 20',
               fig['plant_lag_max_ms'] <= 20, 'ms'),
        Figure('messages lost with the recorder running', fig['lost_messages'], '0', fig['lost_messages'] == 0),
        Figure('real-time bag: ECS samples recorded', ecs, f'>= {0.99 * seconds * 100:.0f}',
               ecs >= 0.99 * seconds * 100),
        Figure('real-time bag size', rt_mb, None, None, 'MB'),
        Figure('lockstep bag: node path max |alpha_hat - live|', diff, '<= 1e-6', diff is not None and diff <= 1e-6,
               'rad'),
        Figure('lockstep bag: live estimates compared', node['size']['compared'],
               f"= {node['size']['live']} (all)", node['size']['compared'] == node['size']['live'] > 0),
        Figure(f'replay BAG speed ({seconds:.0f} s bag, with plots)', res['summary']['speed_vs_realtime'], None,
               None, 'x real time'),
        Figure('node path speed', seconds / node_path_wall, None, None, 'x real time'),
    ]
    return {'benchmark': 'bag', 'figures': figures, 'seconds': seconds,
            'realtime': {k: fig[k] for k in ('cpu_cores', 'cpu_cores_vehicle', 'plant_lag_max_ms',
                                            'lost_messages', 'request_latency_p99_ms')},
            'realtime_bag_topics': rt_counts, 'realtime_bag_mb': rt_mb,
            'lockstep_record_wall_s': record_wall, 'replay_wall_s': replay_wall,
            'node_path_wall_s': node_path_wall, 'node_path': node,
            'replay_speed_vs_realtime': res['summary']['speed_vs_realtime'], 'machine': machine_info()}
