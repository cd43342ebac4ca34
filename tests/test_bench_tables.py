"""BENCHMARKS.md's generated tables (powertrain_sim.bench_tables): blocks replaced from the JSON, prose kept."""
from __future__ import annotations

import json

import pytest

from powertrain_sim import bench_tables

RESULT = {'benchmark': 'fleet', 'figures': [
    {'figure': 'scaling_1_to_2_workers', 'value': 1.8312, 'unit': '', 'target': '>= 1.5 (2 cores)', 'ok': True},
    {'figure': 'drives_per_min_per_core', 'value': 7.25, 'unit': '/min', 'target': None, 'ok': None},
    {'figure': 'failed_drives', 'value': 1, 'unit': '', 'target': '0', 'ok': False}],
    'machine': {'date': '2026-12-23 19:00:00 UTC', 'cpu': 'Xeon', 'cores': 2, 'python': '3.11.7'}}

DOC = """# Benchmarks

Prose that stays.

<!-- bench:fleet -->
old table
<!-- /bench:fleet -->

<!-- bench:graph -->
kept: no graph.json
<!-- /bench:graph -->
tail prose
"""


def test_a_block_becomes_the_table_of_its_json_and_the_rest_stays(tmp_path, capsys):
    (tmp_path / 'bench').mkdir()
    (tmp_path / 'bench' / 'fleet.json').write_text(json.dumps(RESULT))
    md = tmp_path / 'B.md'
    md.write_text(DOC)
    assert bench_tables.main(['--bench', str(tmp_path / 'bench'), '--file', str(md), '--check']) == 1
    assert md.read_text() == DOC                                   # --check writes nothing
    assert bench_tables.main(['--bench', str(tmp_path / 'bench'), '--file', str(md)]) == 0
    text = md.read_text()
    assert 'old table' not in text and 'Prose that stays.' in text and text.endswith('tail prose\n')
    assert '| scaling_1_to_2_workers | 1.831 | >= 1.5 (2 cores) | PASS |' in text
    assert '| drives_per_min_per_core | 7.25 /min | — |  |' in text
    assert '| failed_drives | 1 | 0 | **MISS** |' in text
    assert 'measured 2026-12-23 19:00:00 UTC on Xeon (2 cores)' in text
    assert 'kept: no graph.json' in text and 'no JSON for graph' in capsys.readouterr().err
    # regenerated once, it is up to date
    assert bench_tables.main(['--bench', str(tmp_path / 'bench'), '--file', str(md), '--check']) == 0


def test_bad_inputs_are_named(tmp_path):
    md = tmp_path / 'B.md'
    md.write_text('no blocks\n')
    (tmp_path / 'bench').mkdir()
    with pytest.raises(ValueError, match='no <!-- bench:NAME -->'):
        bench_tables.main(['--bench', str(tmp_path / 'bench'), '--file', str(md)])
    with pytest.raises(ValueError, match='--bench .*nowhere: no such folder'):
        bench_tables.main(['--bench', str(tmp_path / 'nowhere'), '--file', str(md)])
    md.write_text(DOC)
    (tmp_path / 'bench' / 'fleet.json').write_text('{not json')
    with pytest.raises(ValueError, match='fleet.json: not a benchmark result'):
        bench_tables.main(['--bench', str(tmp_path / 'bench'), '--file', str(md)])
