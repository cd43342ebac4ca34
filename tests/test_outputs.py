"""Whole-or-nothing outputs of generate, evaluate, tune, both demos and bench.

For every command: (a) interrupted mid-run (a real SIGINT or SIGTERM to a
subprocess that has visibly started working) it leaves the previous result
byte-for-byte untouched and no partial folder or temporary file beside it;
(b) a finished run replaces a previous result as a whole (a stale file of
the old run is gone); (c) a target that is a file (for evaluate and tune,
whose outputs are files: a folder) is refused with exit code 2 and a
message naming it, before any computation (the computation is replaced by
a trap that fails the test if it is reached); (d) a foreign non-empty
folder is refused without ``--force``. Plus: the option ranges of issue
"CLI option ranges" (clean exit-2 errors instead of hangs and overflows)
and :class:`backlash_common.cli.Progress` on a redirected stream.
"""
from __future__ import annotations

import argparse
import importlib.util
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from backlash_common.cli import Progress, bounded_float, bounded_int, check_range, run_main, seed_int
from backlash_common.outdir import MARKER

from graph_util import next_domain

# ---------------------------------------------------------------- helpers


def snapshot(folder: Path) -> dict:
    """Every file under ``folder`` (relative path -> bytes) and every sub-folder (-> None)."""
    out = {}
    for p in sorted(folder.rglob('*')):
        out[str(p.relative_to(folder))] = None if p.is_dir() else p.read_bytes()
    return out


def previous_result(folder: Path, command: str = 'test', files=('a.csv', 'sub/b.txt')) -> dict:
    """A previous result written by a backlash command (marker file); returns its snapshot."""
    for name in files:
        f = folder / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(f'old content of {name}\n')
    (folder / MARKER).write_text(json.dumps({'command': command}) + '\n')
    return snapshot(folder)


def leftovers(target: Path) -> list:
    """Temporary folders or files of a run beside ``target`` (``.NAME.partial-*``, ``.NAME.part-*``...)."""
    return sorted(p.name for p in target.parent.iterdir()
                  if p.name.startswith(f'.{target.name}.') or p.name.startswith(f'.{target.stem}.part')
                  or p.name.endswith('.part'))


def command_env(tag: str = '', domain: bool = False) -> dict:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1',
               BACKLASH_TEST_TAG=tag or uuid.uuid4().hex)
    if domain:
        env['ROS_DOMAIN_ID'] = str(next_domain('outputs'))
    return env


class Command:
    """A command run as a subprocess, its output collected in a file."""

    def __init__(self, module: str, args: list, cwd: Path, env: dict):
        self.log = cwd / f'{module}.{uuid.uuid4().hex[:6]}.log'
        self.env = env
        self._f = open(self.log, 'w')
        self.proc = subprocess.Popen([sys.executable, '-m', module, *map(str, args)], cwd=cwd, env=env,
                                     stdout=self._f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def output(self) -> str:
        return self.log.read_text()

    def wait_for(self, cond, timeout: float = 60.0, what: str = '') -> None:
        """Poll ``cond()`` until true; fail if the command ends or the time is up first."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return
            if self.proc.poll() is not None:
                pytest.fail(f'the command ended (exit {self.proc.returncode}) before {what}:\n{self.output()}')
            time.sleep(0.02)
        self.stop(signal.SIGKILL)
        pytest.fail(f'not within {timeout} s: {what}\n{self.output()}')

    def stop(self, sig: int, timeout: float = 60.0) -> int:
        """Send ``sig``; its exit code."""
        self.proc.send_signal(sig)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            pytest.fail(f'no exit within {timeout} s of signal {sig}:\n{self.output()}')
        self._f.close()
        return code


def partial_of(target: Path):
    return lambda: any(target.parent.glob(f'.{target.name}.partial-*'))


def tagged_processes(tag: str) -> list:
    """PIDs of live processes whose environment holds BACKLASH_TEST_TAG=tag (our command's nodes)."""
    found = []
    needle = f'BACKLASH_TEST_TAG={tag}'.encode()
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            if needle in (d / 'environ').read_bytes().split(b'\0'):
                status = (d / 'status').read_text()
                if '\nState:\tZ' not in status:
                    found.append(int(d.name))
        except OSError:
            continue
    return found


def assert_interrupted(cmd: Command, sig: int, target: Path, before: dict) -> None:
    """The command ended by ``sig`` as run_main does, the previous result is untouched, nothing partial."""
    code = cmd.stop(sig)
    out = cmd.output()
    assert code == 128 + sig, out
    assert ('interrupted' if sig == signal.SIGINT else 'terminated') in out, out
    assert snapshot(target) == before
    assert leftovers(target) == [], out


def trap(*_a, **_k):
    raise AssertionError('the computation started although the target is refused first')


def run_cli(main, argv, capsys):
    """(exit code, stderr) of a CLI main run as its ``__main__`` does (argparse errors included)."""
    try:
        code = run_main(main, argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


# ---------------------------------------------------------------- generate
from powertrain_sim import generate as generate_mod  # noqa: E402


def test_generate_sigint_during_simulation_leaves_previous_set(tmp_path):
    out = tmp_path / 'drive'
    out.mkdir()
    before = previous_result(out, 'generate')
    cmd = Command('powertrain_sim.generate', [out, '--seconds', '600'], tmp_path, command_env())
    cmd.wait_for(lambda: 'simulating:' in cmd.output(), what='a progress line')
    assert_interrupted(cmd, signal.SIGINT, out, before)


def test_generate_interrupted_while_writing_leaves_previous_set(tmp_path, monkeypatch):
    """Ctrl-C while the new set's files are being written (chunk by chunk): nothing of it remains."""
    from powertrain_sim import dataset
    out = tmp_path / 'drive'
    generate_mod.main([str(out), '--quiet', '--scenario', 'tip_in', '--seconds', '0.5'])
    before = snapshot(out)
    real = dataset._edge_rows

    def interrupted_after_first_file(stamps):
        if any(out.parent.glob('.drive.partial-*/engine_pulses.csv')):
            raise KeyboardInterrupt
        return real(stamps)
    monkeypatch.setattr(dataset, '_edge_rows', interrupted_after_first_file)
    assert run_main(generate_mod.main, [str(out), '--quiet', '--scenario', 'tip_in', '--seconds', '1']) == 130
    assert snapshot(out) == before and leftovers(out) == []


def test_generate_no_truth_replaces_old_truth(tmp_path):
    """The bug: generate --no-truth into an old data set left its truth.csv, which then scored the
    new drive. Now the folder is replaced as a whole."""
    out = tmp_path / 'drive'
    generate_mod.main([str(out), '--quiet', '--scenario', 'tip_in', '--seconds', '0.5'])
    assert (out / 'truth.csv').is_file()
    (out / 'stale.png').write_text('from an older run')
    assert generate_mod.main([str(out), '--quiet', '--scenario', 'tip_in', '--seconds', '0.6',
                              '--no-truth']) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {'engine_pulses.csv', 'wheel_pulses.csv', 'ecs.csv', 'vehicle.yaml', 'generation.json',
                     MARKER}
    assert json.loads((out / 'generation.json').read_text())['seconds'] == 0.6
    assert leftovers(out) == []


def test_generate_file_target_refused_before_simulating(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(generate_mod, 'simulate', trap)
    target = tmp_path / 'drive'
    target.write_text('a file')
    code, err = run_cli(generate_mod.main, [str(target), '--quiet'], capsys)
    assert code == 2 and f'OUT_DIR {target}: exists and is not a folder' in err
    assert target.read_text() == 'a file'


def test_generate_foreign_folder_needs_force(tmp_path, capsys, monkeypatch):
    target = tmp_path / 'mine'
    target.mkdir()
    (target / 'thesis.tex').write_text('precious')
    with monkeypatch.context() as m:
        m.setattr(generate_mod, 'simulate', trap)
        code, err = run_cli(generate_mod.main, [str(target), '--quiet'], capsys)
    assert code == 2 and str(target) in err and '--force' in err
    assert (target / 'thesis.tex').read_text() == 'precious'
    assert generate_mod.main([str(target), '--quiet', '--scenario', 'tip_in', '--seconds', '0.3',
                              '--force']) == 0
    assert not (target / 'thesis.tex').exists() and (target / 'engine_pulses.csv').is_file()


# ---------------------------------------------------------------- evaluate
from backlash_controller import evaluate as evaluate_mod  # noqa: E402


def _old_files(tmp_path):
    out, png = tmp_path / 'ev.json', tmp_path / 'ev.png'
    out.write_text('{"old": true}\n')
    png.write_bytes(b'old png')
    return out, png


def test_evaluate_sigint_leaves_previous_files(tmp_path):
    out, png = _old_files(tmp_path)
    before = snapshot(tmp_path)
    cmd = Command('backlash_controller.evaluate',
                  ['--controller', 'all', '--estimated', '--out', out, '--plot', png], tmp_path, command_env())
    cmd.wait_for(lambda: 'evaluate: pid on tip_in' in cmd.output(), what='the second controller started')
    code = cmd.stop(signal.SIGINT)
    assert code == 130, cmd.output()
    assert {k: v for k, v in snapshot(tmp_path).items() if not k.endswith('.log')} == \
        {k: v for k, v in before.items() if not k.endswith('.log')}
    assert leftovers(out) == [] and leftovers(png) == []


def test_evaluate_failing_plot_writes_no_json(tmp_path, monkeypatch):
    from backlash_controller import plots
    out, png = _old_files(tmp_path)

    def broken(res, path, title=''):
        Path(path).write_bytes(b'half a png')
        raise RuntimeError('plot failed')
    monkeypatch.setattr(plots, 'plot_loop', broken)
    with pytest.raises(RuntimeError, match='plot failed'):
        evaluate_mod.main(['--controller', 'pid', '--out', str(out), '--plot', str(png)])
    assert out.read_text() == '{"old": true}\n' and png.read_bytes() == b'old png'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['ev.json', 'ev.png']


def test_evaluate_replaces_both_files(tmp_path):
    out, png = _old_files(tmp_path)
    assert evaluate_mod.main(['--controller', 'pid', '--out', str(out), '--plot', str(png)]) == 0
    assert json.loads(out.read_text())['controller'] == 'pid'
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['ev.json', 'ev.png']


def test_evaluate_folder_out_refused_before_computing(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(evaluate_mod, 'evaluate', trap)
    monkeypatch.setattr(evaluate_mod, 'evaluate_drive', trap)
    code, err = run_cli(evaluate_mod.main, ['--controller', 'pid', '--out', str(tmp_path)], capsys)
    assert code == 2 and f'--out {tmp_path}: is a folder' in err
    code, err = run_cli(evaluate_mod.main, ['--controller', 'pid', '--out', str(tmp_path / 'x.json'),
                                            '--plot', str(tmp_path)], capsys)
    assert code == 2 and f'--plot {tmp_path}: is a folder' in err
    blocker = tmp_path / 'file'
    blocker.write_text('')
    code, err = run_cli(evaluate_mod.main, ['--controller', 'pid', '--out', str(blocker / 'x.json')], capsys)
    assert code == 2 and f'{blocker} is not a folder' in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ['file']


def test_evaluate_all_one_table_one_json(tmp_path, capsys):
    from backlash_controller.laws import CONTROLLERS
    out = tmp_path / 'all.json'
    assert evaluate_mod.main(['--controller', 'all', '--out', str(out), '--plot', str(tmp_path / 'a.png')]) == 0
    d = json.loads(out.read_text())
    assert d['controller'] == 'all' and d['scenario'] == 'tip_in'
    assert [r['controller'] for r in d['records']] == list(CONTROLLERS)
    assert all(r['seed'] == 0 and r['alpha_scale'] == 1.0 for r in d['records'])
    lines = capsys.readouterr().out.splitlines()
    head = next(k for k, line in enumerate(lines) if line.startswith('controller'))
    assert all(w in lines[head] for w in ('rise time', 'contact jerk', 'time to contact', 'traverse'))
    rows = lines[head + 2:head + 2 + len(CONTROLLERS)]
    assert [r.split()[0] for r in rows] == list(CONTROLLERS)
    for r, rec in zip(rows, d['records']):   # the table shows each record's metrics
        assert r.split()[1] == f"{rec['metrics']['rise_time']:.3f}"
    assert (tmp_path / 'a.png').stat().st_size > 10_000


def test_evaluate_all_drive_table(tmp_path, capsys):
    out = tmp_path / 'all.json'
    assert evaluate_mod.main(['--controller', 'all', '--scenario', 'drive', '--seconds', '8',
                              '--out', str(out)]) == 0
    d = json.loads(out.read_text())
    from backlash_controller.laws import CONTROLLERS
    assert d['seconds'] == 8 and len(d['records']) == len(CONTROLLERS) and all('summary' in r for r in d['records'])
    text = capsys.readouterr().out
    assert 'worst c.jerk in' in text and 'mean rise out' in text and 'chatter' in text
    from backlash_controller.report import fmt
    lq = next(r for r in d['records'] if r['controller'] == 'lq')['summary']
    assert fmt(lq['tip_in']['rise_time_mean']) in [ln for ln in text.splitlines() if ln.startswith('lq ')][0]


# ---------------------------------------------------------------- tune
from backlash_controller import tune as tune_mod  # noqa: E402

TINY_TUNE = ['--controller', 'pid', '--iterations', '2', '--restarts', '0', '--check', 'none']


def test_tune_sigint_leaves_previous_file(tmp_path):
    out = tmp_path / 'pid.yaml'
    out.write_text('# previous tuning\n')
    before = snapshot(tmp_path)
    cmd = Command('backlash_controller.tune', ['--controller', 'pid', '--iterations', '200', '--restarts', '0',
                                                '--check', 'none', '--out', out], tmp_path, command_env())
    cmd.wait_for(lambda: 'one evaluation took' in cmd.output(), what='the duration estimate')
    assert 'about' in cmd.output()
    code = cmd.stop(signal.SIGINT)
    assert code == 130, cmd.output()
    assert {k: v for k, v in snapshot(tmp_path).items() if not k.endswith('.log')} == \
        {k: v for k, v in before.items() if not k.endswith('.log')}
    assert leftovers(out) == []


def test_tune_replaces_file_atomically(tmp_path, capsys):
    out = tmp_path / 'pid.yaml'
    out.write_text('# previous tuning\n')
    assert tune_mod.main(TINY_TUNE + ['--out', str(out)]) == 0
    assert 'pid tuned by python -m backlash_controller.tune' in out.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['pid.yaml']
    err = capsys.readouterr().err
    assert 'one evaluation took' in err and 'at most 2 evaluations' in err


def test_tune_default_out_is_results_not_shipped(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert tune_mod.main(TINY_TUNE + ['--quiet']) == 0
    assert (tmp_path / 'results' / 'tune' / 'pid.yaml').is_file()


def test_tune_folder_out_refused_before_tuning(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(tune_mod, 'tune', trap)
    code, err = run_cli(tune_mod.main, TINY_TUNE + ['--out', str(tmp_path)], capsys)
    assert code == 2 and f'--out {tmp_path}: is a folder' in err


def test_tune_shipped_file_needs_force(tmp_path, capsys, monkeypatch):
    """A file under the shipped config folder (here a copy, BACKLASH_CONFIG_DIR) only with --force."""
    from backlash_common.vehicle import config_dir
    shipped = tmp_path / 'config'
    shutil.copytree(config_dir(), shipped)
    monkeypatch.setenv('BACKLASH_CONFIG_DIR', str(shipped))
    target = shipped / 'controllers' / 'pid.yaml'
    before = target.read_bytes()
    with monkeypatch.context() as m:
        m.setattr(tune_mod, 'tune', trap)
        code, err = run_cli(tune_mod.main, TINY_TUNE + ['--out', str(target)], capsys)
    assert code == 2 and f'--out {target}: is in the shipped config folder' in err and '--force' in err
    assert target.read_bytes() == before
    assert tune_mod.main(TINY_TUNE + ['--out', str(target), '--force', '--quiet']) == 0
    assert target.read_bytes() != before and 'tuned by' in target.read_text()


# ---------------------------------------------------------------- demos (ROS graph)
from powertrain_sim import demo as sim_demo  # noqa: E402
from backlash_controller import demo as ctl_demo  # noqa: E402

needs_ros = pytest.mark.skipif(importlib.util.find_spec('rclpy') is None, reason='needs rclpy (ROS 2)')


@needs_ros
def test_sim_demo_sigint_leaves_previous_result_and_stops_nodes(tmp_path):
    out = tmp_path / 'demo'
    out.mkdir()
    before = previous_result(out, 'demo')
    env = command_env(domain=True)
    # (11 s: the longest tip-in the engine's speed range allows; about 10 s of wall time here)
    cmd = Command('powertrain_sim.demo', ['--out', out, '--seconds', '11', '--quiet'], tmp_path, env)
    # the graph's logs are written into the temporary folder
    cmd.wait_for(lambda: any(out.parent.glob('.demo.partial-*/logs/plant.log'))
                 and len(tagged_processes(env['BACKLASH_TEST_TAG'])) >= 3,
                 what='plant and scenario running, their logs in the partial folder')
    time.sleep(1.0)
    assert_interrupted(cmd, signal.SIGINT, out, before)
    assert tagged_processes(env['BACKLASH_TEST_TAG']) == []   # plant and scenario stopped too


@needs_ros
def test_sim_demo_replaces_previous_result(tmp_path):
    out = tmp_path / 'demo'
    out.mkdir()
    previous_result(out, 'demo', files=('stale.png', 'logs/old_node.log'))
    cmd = Command('powertrain_sim.demo', ['--out', out, '--seconds', '2', '--t0', '1', '--quiet'], tmp_path,
                  command_env(domain=True))
    assert cmd.proc.wait(120) == 0, cmd.output()
    names = {str(p.relative_to(out)) for p in out.rglob('*')}
    assert {'summary.json', 'tip_in.png', 'truth.csv', 'ecs.csv', 'logs/plant.log', MARKER} <= names
    assert 'stale.png' not in names and 'logs/old_node.log' not in names
    assert f'wrote {out / "summary.json"}, {out / "tip_in.png"}' in cmd.output()
    assert leftovers(out) == []


class _NoTruth:
    """What a recorder of a failed graph holds: nothing."""
    status = []

    def truth_arrays(self):
        return {'t': []}


def _failing_graph(logs: dict):
    """A ``record_graph`` that writes the node logs ``logs`` (name: text) and fails (exit code 1)."""
    def failing_graph(config, overrides, timeout, log_dir, **kw):
        log_dir.mkdir(parents=True)
        for name, text in logs.items():
            (log_dir / f'{name}.log').write_text(text)
        return _NoTruth(), 1
    return failing_graph


def test_demo_failed_graph_keeps_previous_result_and_the_logs(tmp_path, capsys, monkeypatch):
    """A graph that fails: OUT stays as it was, the node logs move to OUT.failed-logs/."""
    monkeypatch.setattr(sim_demo, 'record_graph', _failing_graph({'plant': 'plant: it broke\n'}))
    out = tmp_path / 'demo'
    out.mkdir()
    before = previous_result(out, 'demo')
    code, err = run_cli(sim_demo.main, ['--out', str(out), '--quiet'], capsys)
    assert code == 1 and f'{out} left as it was' in err and f'node logs in {out}.failed-logs' in err
    assert snapshot(out) == before and leftovers(out) == []
    assert (tmp_path / 'demo.failed-logs' / 'plant.log').read_text() == 'plant: it broke\n'
    assert err.endswith('they end:\n--- plant:\nplant: it broke\n')   # the log's tail in the message


def test_demo_realtime_failed_graph_says_how_the_node_logs_end(tmp_path, capsys, monkeypatch):
    """``demo --realtime`` on a graph that failed: no timing figures are read (the nodes never wrote
    them; CI once got a FileNotFoundError instead of the logs); the error ends with each log's tail."""
    plant = 'plant: starting\n' + ''.join(f'frame {i}\n' for i in range(20))
    monkeypatch.setattr(sim_demo, 'record_graph', _failing_graph({'plant': plant, 'arbiter': ''}))
    out = tmp_path / 'demo'
    code, err = run_cli(ctl_demo.main, ['--out', str(out), '--realtime', '--seconds', '10'], capsys)
    assert code == 1 and 'the graph failed (exit code 1' in err and 'No such file' not in err, err
    tail = ''.join(f'frame {i}\n' for i in range(8, 20))
    assert err.endswith(f'they end:\n--- arbiter:\n(empty)\n--- plant:\n{tail}'), err
    assert not out.exists() and (tmp_path / 'demo.failed-logs' / 'plant.log').is_file()


def _refuses_file_and_foreign_folder(main, tmp_path, capsys) -> None:
    """--out naming a file, then a non-empty folder no backlash command wrote: exit 2, untouched."""
    target = tmp_path / 'demo'
    target.write_text('a file')
    code, err = run_cli(main, ['--out', str(target)], capsys)
    assert code == 2 and f'--out {target}: exists and is not a folder' in err
    target.unlink()
    target.mkdir()
    (target / 'notes.txt').write_text('mine')
    code, err = run_cli(main, ['--out', str(target)], capsys)
    assert code == 2 and '--force' in err and (target / 'notes.txt').read_text() == 'mine'


def test_sim_demo_file_and_foreign_folder_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sim_demo, 'record_graph', trap)
    _refuses_file_and_foreign_folder(sim_demo.main, tmp_path, capsys)


@needs_ros
def test_closed_loop_demo_sigterm_leaves_previous_result(tmp_path):
    """make demo's 7 processes: SIGTERM once every node has started and logs into the partial folder."""
    out = tmp_path / 'demo'
    out.mkdir()
    before = previous_result(out, 'demo')
    env = command_env(domain=True)
    cmd = Command('backlash_controller.demo', ['--out', out, '--seconds', '60'], tmp_path, env)
    nodes = ('plant', 'scenario', 'engine_prefilter', 'wheel_prefilter', 'size_estimator', 'state_estimator',
             'arbiter')
    cmd.wait_for(lambda: all(any(out.parent.glob(f'.demo.partial-*/logs/{n}.log')) for n in nodes)
                 and len(tagged_processes(env['BACKLASH_TEST_TAG'])) >= 8,
                 timeout=90, what='the 7 nodes started, their logs in the partial folder')
    time.sleep(1.0)
    assert_interrupted(cmd, signal.SIGTERM, out, before)
    assert tagged_processes(env['BACKLASH_TEST_TAG']) == []


@needs_ros
def test_closed_loop_demo_replaces_previous_result(tmp_path):
    """A second make demo into the first's folder: no --force needed, replaced as a whole."""
    out = tmp_path / 'demo'
    out.mkdir()
    previous_result(out, 'demo', files=('manoeuvre_9_tip_in.png',))
    cmd = Command('backlash_controller.demo', ['--out', out, '--seconds', '5'], tmp_path, command_env(domain=True))
    assert cmd.proc.wait(180) == 0, cmd.output()
    names = {str(p.relative_to(out)) for p in out.rglob('*')}
    assert {'summary.json', 'drive.png', 'truth.csv', 'logs/arbiter.log', MARKER} <= names
    assert 'manoeuvre_9_tip_in.png' not in names
    assert json.loads((out / 'summary.json').read_text())['seconds'] == 5
    assert leftovers(out) == []


def test_closed_loop_demo_file_and_foreign_folder_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(ctl_demo, 'run_graph', trap)
    _refuses_file_and_foreign_folder(ctl_demo.main, tmp_path, capsys)


# ---------------------------------------------------------------- bench
from powertrain_sim import bench as bench_mod  # noqa: E402


def _previous_bench(out: Path) -> dict:
    out.mkdir()
    return previous_result(out, 'bench', files=('plant.json', 'control.json', 'control.png', 'stale.txt'))


def test_bench_sigint_leaves_previous_result(tmp_path):
    out = tmp_path / 'bench'
    before = _previous_bench(out)
    cmd = Command('powertrain_sim.bench', ['--out', out, '--only', 'plant'], tmp_path, command_env())
    cmd.wait_for(lambda: 'bench: running plant' in cmd.output() and partial_of(out)(),
                 what='the plant benchmark started')
    time.sleep(0.5)
    assert_interrupted(cmd, signal.SIGINT, out, before)


def test_bench_only_keeps_the_other_benchmarks_files(tmp_path):
    out = tmp_path / 'bench'
    before = _previous_bench(out)
    code = bench_mod.main(['--out', str(out), '--only', 'plant'])
    after = snapshot(out)
    assert after['control.json'] == before['control.json'] and after['control.png'] == before['control.png']
    plant = json.loads(after['plant.json'])
    assert 'stale.txt' not in after and plant['benchmark'] == 'plant'
    # the exit code says whether a target was missed (the speed itself is the benchmark's business: a
    # slow machine misses realtime_factor >= 20, and then the code is 1)
    assert code == (1 if any(f['ok'] is False for f in plant['figures']) else 0)
    assert leftovers(out) == []


def test_bench_file_and_foreign_folder_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(bench_mod, 'bench_plant', trap)
    target = tmp_path / 'bench'
    target.write_text('a file')
    code, err = run_cli(bench_mod.main, ['--out', str(target), '--only', 'plant'], capsys)
    assert code == 2 and f'--out {target}: exists and is not a folder' in err
    target.unlink()
    target.mkdir()
    (target / 'notes.txt').write_text('mine')
    code, err = run_cli(bench_mod.main, ['--out', str(target), '--only', 'plant'], capsys)
    assert code == 2 and '--force' in err and (target / 'notes.txt').read_text() == 'mine'


# ---------------------------------------------------------------- option ranges
@pytest.mark.parametrize('main, argv, message', [
    (evaluate_mod.main, ['--controller', 'pid', '--out', 'x.json', '--alpha-scale', '1e300'],
     '--alpha-scale must be a number within [0.1, 10]'),
    (evaluate_mod.main, ['--controller', 'pid', '--out', 'x.json', '--noise', '2'], '--noise must be'),
    (evaluate_mod.main, ['--controller', 'pid', '--out', 'x.json', '--rate', '1e9'], '--rate must be'),
    (evaluate_mod.main, ['--controller', 'pid', '--out', 'x.json', '--seed', '-1'], '--seed must be an integer'),
    (evaluate_mod.main, ['--controller', 'pid', '--out', 'x.json', '--scenario', 'drive', '--seconds', '1e9'],
     '--seconds must be a number within [5, 3600] s'),
    (generate_mod.main, ['d', '--alpha', '1e300'], '--alpha must be a number within [0, 0.5] rad'),
    (generate_mod.main, ['d', '--seconds', '1e9'], '--seconds must be a number within (0, 3600] s'),
    (generate_mod.main, ['d', '--seconds', 'nan'], '--seconds must be'),
    (generate_mod.main, ['d', '--seed', '1.5'], '--seed must be an integer within [0, 4294967295]'),
    (generate_mod.main, ['d', '--jitter', 'inf'], '--jitter must be'),
    (generate_mod.main, ['d', '--ecs-clock-offset', '1e9'], '--ecs-clock-offset must be'),
    (tune_mod.main, ['--controller', 'pid', '--iterations', '0'], '--iterations must be an integer within [1'),
    (tune_mod.main, ['--controller', 'pid', '--restarts', '1e9'], '--restarts must be an integer'),
    (tune_mod.main, ['--controller', 'pid', '--jerk-margin', '5'], '--jerk-margin must be'),
    (bench_mod.main, ['--graph-seconds', '1e9'], '--graph-seconds must be a number within [30, 3600] s'),
    (sim_demo.main, ['--seconds', '1e9'], '--seconds must be'),
    (ctl_demo.main, ['--seconds', '1e9'], '--seconds must be'),
    (ctl_demo.main, ['--alpha', '0'], '--alpha must be a number within (0, 0.5] rad'),
])
def test_option_out_of_range_is_exit_2_naming_it(main, argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, err = run_cli(main, argv, capsys)
    assert code == 2 and message in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize('module, argv', [
    ('backlash_controller.evaluate', ['--controller', 'pid', '--out', 'x.json', '--alpha-scale', '1e300']),
    ('powertrain_sim.generate', ['d', '--alpha', '1e300']),
    ('powertrain_sim.generate', ['d', '--seconds', '1e9']),
])
def test_known_bad_cases_end_at_once(module, argv, tmp_path):
    """Once a hang in the sensor model's cubic solve, a NaN-to-int crash and a silent start of a
    31-year simulation: now the option's range, exit code 2, at once."""
    t = time.monotonic()
    r = subprocess.run([sys.executable, '-m', module, *argv], cwd=tmp_path, env=command_env(),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and 'must be' in r.stderr and 'Traceback' not in r.stderr
    assert time.monotonic() - t < 30 and list(tmp_path.iterdir()) == []


def test_bounded_types():
    f = bounded_float('--x', 0, 10, 's', lo_open=True)
    assert f('10') == 10.0 and f('1e-9') == 1e-9
    for bad in ('0', '10.5', 'nan', 'inf', '-inf', '1e400', 'ten', ''):
        with pytest.raises(argparse.ArgumentTypeError, match=r"--x must be a number within \(0, 10\] s"):
            f(bad)
    i = bounded_int('--n', 1, 5)
    assert i('5') == 5 and isinstance(i('3'), int)
    for bad in ('0', '6', '1.5', '1e3', 'x'):
        with pytest.raises(argparse.ArgumentTypeError, match=r'--n must be an integer within \[1, 5\]'):
            i(bad)
    assert seed_int()('4294967295') == 2 ** 32 - 1
    with pytest.raises(argparse.ArgumentTypeError):
        seed_int()('4294967296')
    assert bounded_float('--y', lo=0).text == 'a number >= 0'
    assert check_range('rate', 100.0, 10, 1000, 'Hz') == 100.0
    with pytest.raises(ValueError, match=r"rate must be a number within \[10, 1000\] Hz, got nan"):
        check_range('rate', float('nan'), 10, 1000, 'Hz')
    with pytest.raises(ValueError, match=r'n must be an integer within \[0, 3\], got 4'):
        check_range('n', 4, 0, 3)


def test_help_shows_ranges_and_tune_duration(capsys):
    with pytest.raises(SystemExit):
        tune_mod.main(['--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert 'an integer within [1, 100000]' in text
    assert 'about 15 min for pid and pid_comp and 30 min for the laws with gap_at_tip' in text
    with pytest.raises(SystemExit):
        generate_mod.main(['--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert 'a number within (0, 3600] s' in text and 'a number within [0, 0.5] rad' in text


# ---------------------------------------------------------------- Progress


class FakeClock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


class Stream(io.StringIO):
    def __init__(self, tty: bool):
        super().__init__()
        self.tty = tty

    def isatty(self):
        return self.tty


def test_progress_redirected_whole_lines_every_10_s():
    """A slow run (200 s wall for the total, reports every 0.5 s): a line per 10 s, not per 0.5 s."""
    clock, stream = FakeClock(), Stream(tty=False)
    prog = Progress(100.0, 'simulating', stream=stream, clock=clock)
    stamps = []
    for k in range(1, 401):
        clock.t += 0.5
        before = stream.getvalue().count('\n')
        prog(k * 0.25)
        if stream.getvalue().count('\n') > before:
            stamps.append(clock.t)
    prog(100.0)   # a repeated final report prints nothing more
    text = stream.getvalue()
    lines = text.splitlines()
    assert '\r' not in text and text.endswith('\n')
    assert len(lines) == 20 and len(stamps) == 20
    assert all(b - a >= 10.0 for a, b in zip(stamps, stamps[1:]))
    assert lines[-1].startswith('simulating: 100.0/100.0 s (100 %')


def test_progress_redirected_fast_run_every_10_percent():
    """A fast run (1 s wall): a line per 10 % of the total, the last one included once."""
    clock, stream = FakeClock(), Stream(tty=False)
    prog = Progress(50.0, 'replaying', stream=stream, clock=clock)
    for k in range(1, 101):
        clock.t += 0.01
        prog(k * 0.5)
    lines = stream.getvalue().splitlines()
    assert [ln.split()[1] for ln in lines] == [f'{5.0 * j:.1f}/50.0' for j in range(1, 11)]


def test_progress_terminal_rewrites_one_line():
    clock, stream = FakeClock(), Stream(tty=True)
    prog = Progress(10.0, 'simulating', stream=stream, clock=clock)
    for k in range(1, 101):
        clock.t += 0.1
        prog(k * 0.1)
    text = stream.getvalue()
    assert text.count('\n') == 1 and text.endswith('\n')
    assert 19 <= text.count('\r') <= 22   # one update per 0.5 s over 10 s, plus the first and the last
