"""A node process that hangs after its ROS context stopped ends anyway (rclpy 7.1.6 teardown hangs)."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

HANG = '''
import time, rclpy
from backlash_common import ros
rclpy.init()
ros.start_shutdown_watchdog(grace=1.0)
ros.WATCHDOG_EXIT_CODE[0] = {code}
rclpy.try_shutdown()
time.sleep(60)   # a teardown that never returns
'''


def _run(code: int):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, '-c', HANG.format(code=code)], capture_output=True, text=True,
                       timeout=30, env=env)
    return p, time.monotonic() - t0


def test_watchdog_ends_a_hung_teardown_with_the_nodes_exit_code():
    p, wall = _run(0)
    assert p.returncode == 0, p.stderr
    assert 'shutdown watchdog' in p.stderr and 'line 8 in <module>' in p.stderr  # where it hung: the sleep
    assert wall < 20  # 1 s grace, not the 60 s sleep
    p, _ = _run(2)
    assert p.returncode == 2


def test_watchdog_does_not_fire_while_the_context_is_alive():
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    code = ('import time, rclpy\nfrom backlash_common import ros\nrclpy.init()\n'
            'ros.start_shutdown_watchdog(grace=0.2)\ntime.sleep(1.5)\nprint("alive")\n')
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=30, env=env)
    assert p.returncode == 0 and 'alive' in p.stdout and 'watchdog' not in p.stderr


def test_watchdog_fires_after_sigint_when_the_main_thread_hangs():
    """SIGINT shuts the context down (rclpy's handler); a main thread that ignores it still ends."""
    import signal
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    code = ('import sys, time, rclpy\nfrom backlash_common import ros\nrclpy.init()\n'
            'ros.start_shutdown_watchdog(grace=1.0)\n'
            'while True:\n    try:\n        print("ready", flush=True)\n        time.sleep(60)\n'
            '    except KeyboardInterrupt:\n        pass\n')
    # ("ready" inside the try: a SIGINT right after it, outside, ended the process by
    # SIGINT on a loaded machine -- Python re-raises an uncaught KeyboardInterrupt so)
    proc = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    try:
        assert proc.stdout.readline().strip() == 'ready'
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 0 and 'shutdown watchdog' in proc.stderr.read()


DEAF = '''
import signal, sys, time
from backlash_common import ros
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
ros._dump_stacks_on_sigusr1()
print('deaf', flush=True)
def hung_in_teardown():
    time.sleep(60)
hung_in_teardown()
'''


def _runner_with(tmp_path, deaf_name: str):
    """A GraphRunner holding a 'plant' that ends the run and a node deaf to SIGINT and SIGTERM."""
    from powertrain_sim.graph import GraphSpec
    from powertrain_sim.run_graph import GraphRunner
    runner = GraphRunner(GraphSpec(name='t', namespace='', nodes=[], source=Path('test')), echo=False)
    log = open(tmp_path / f'{deaf_name}.log', 'w')
    runner.procs['plant'] = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(1.5)'])
    runner.procs[deaf_name] = subprocess.Popen([sys.executable, '-c', DEAF], stdout=log, stderr=subprocess.STDOUT)
    return runner, log


def test_a_node_deaf_to_sigint_after_the_run_ended_dumps_its_stacks_and_is_killed(tmp_path, capsys):
    runner, log = _runner_with(tmp_path, 'scenario')
    end = time.monotonic() + 20
    while runner.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
    assert runner.first_exit == ('plant', 0)
    t0 = time.monotonic()
    runner.stop(grace=0.5)
    log.close()
    assert runner.codes['scenario'] == -9 and runner.killed == {'scenario'}
    assert time.monotonic() - t0 < 6
    # the run's work was done: a warning, not a failure; the stack says where it hung
    assert runner.exit_code() == 0
    assert "node 'scenario' did not stop on SIGINT or SIGTERM" in capsys.readouterr().out
    text = (tmp_path / 'scenario.log').read_text()
    assert 'deaf' in text and 'hung_in_teardown' in text


SPINNING = DEAF.replace('\nhung_in_teardown()\n', '\nwhile True:\n    pass\n')


def test_the_busy_threads_are_noted_when_nodes_must_be_killed(tmp_path, capsys):
    """A node deaf to SIGINT and SIGTERM that spins: before the SIGKILL the runner notes the machine's busy
    threads (printed, in LOG_DIR/busy_threads.txt, at the end of the log tails): the spinning node's
    thread is there, with its share of a core and its scheduling policy."""
    from powertrain_sim.demo import node_log_tails
    from powertrain_sim.graph import GraphSpec
    from powertrain_sim.run_graph import BUSY_THREADS, GraphRunner
    runner = GraphRunner(GraphSpec(name='t', namespace='', nodes=[], source=Path('test')), echo=False,
                         log_dir=tmp_path)
    with open(tmp_path / 'scenario.log', 'w') as log:
        proc = runner.procs['scenario'] = subprocess.Popen([sys.executable, '-c', SPINNING], stdout=log,
                                                           stderr=subprocess.STDOUT)
        time.sleep(1.0)
        runner.stop(grace=0.5)
    assert runner.codes['scenario'] == -9 and runner.killed == {'scenario'}
    text = (tmp_path / BUSY_THREADS).read_text()
    assert f'nodes that ignored SIGINT and SIGTERM: scenario {proc.pid}' in text
    row = next(line.split() for line in text.splitlines()[2:] if line.split()[:2] == [str(proc.pid)] * 2)
    assert row[4] == 'R' and float(row[5]) >= 25 and row[7:] == ['OTHER', '0'], row
    assert text.strip() in capsys.readouterr().out
    assert node_log_tails(tmp_path).endswith(text.rstrip()) and '--- busy_threads.txt:' in node_log_tails(tmp_path)


def test_a_recorder_that_had_to_be_killed_fails_the_run(tmp_path):
    runner, log = _runner_with(tmp_path, 'bag_recorder')     # its bag is left without metadata
    end = time.monotonic() + 20
    while runner.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
    runner.stop(grace=0.5)
    log.close()
    assert runner.exit_code() == 1
