"""The CSV table reader block by block (issue 12, 4b): the same columns and the same messages
(file, data row, file line, column) whatever the block length."""
from __future__ import annotations

import numpy as np
import pytest

from backlash_estimator.dataset_io import CELL_RANGES, TIME_RANGE
from backlash_estimator.table_io import DatasetError, TableStream, read_table


def _stream(path, block_lines):
    return TableStream(path, ('t', 'torque_request', 'engine_torque'), ('engine_speed',),
                       ranges=CELL_RANGES['ecs.csv'], increasing='t', block_lines=block_lines)


def _read(path, block_lines):
    s = _stream(path, block_lines)
    parts = list(s.blocks())
    return {n: np.concatenate([p[n] for p in parts]) for n in s.wanted}, len(parts), s


def _ecs_text(n: int, comment_every: int = 0) -> str:
    lines = ['# logger preamble', '', 't,torque_request,engine_torque,status']
    for k in range(n):
        if comment_every and k % comment_every == 3:
            lines.append('  # a comment line')
            lines.append('   ')
        lines.append(f'{0.01 * (k + 1):.2f},{k % 7 - 3}.5,{k % 5}.25,{k % 2}')
    return '\n'.join(lines) + '\n'


@pytest.mark.parametrize('block_lines', [1, 7, 64, 10 ** 6])
def test_blocks_give_the_whole_table(tmp_path, block_lines):
    f = tmp_path / 'ecs.csv'
    f.write_text(_ecs_text(300, comment_every=17))
    cols, n_blocks, s = _read(f, block_lines)
    whole, ignored = read_table(f, ('t', 'torque_request', 'engine_torque'), ('engine_speed',))
    assert ignored == s.ignored == ('status',)
    assert n_blocks >= (2 if block_lines < 300 else 1)
    for k in whole:
        assert np.array_equal(cols[k], whole[k]), k
    assert len(cols['t']) == 300 and cols['t'][-1] == pytest.approx(3.0)


def _error(f, block_lines) -> str:
    with pytest.raises(DatasetError) as e:
        _read(f, block_lines)
    return str(e.value)


@pytest.mark.parametrize('block_lines', [5, 64, 10 ** 6])
def test_the_messages_name_the_same_row_and_line_in_any_block(tmp_path, block_lines):
    f = tmp_path / 'ecs.csv'
    text = _ecs_text(120, comment_every=17).splitlines()
    # data row 100: find its file line (3 lines before the header's end, comments in between)
    rows = [i for i, line in enumerate(text) if line and line[0].isdigit()]
    line_100 = rows[99] + 1
    bad = list(text)
    bad[rows[99]] = '1.00,abc,0.25,0'
    f.write_text('\n'.join(bad) + '\n')
    assert _error(f, block_lines) == (f"{f}: data row 100 (file line {line_100}), column 'torque_request': "
                                      "'abc' is not a number")
    bad = list(text)
    bad[rows[99]] = '1.00,9999,0.25,0'
    f.write_text('\n'.join(bad) + '\n')
    assert f'data row 100 (file line {line_100}), column \'torque_request\': 9999 Nm is outside' \
        in _error(f, block_lines)
    bad = list(text)
    bad[rows[99]] = bad[rows[98]]       # a duplicate time, also across a block border
    f.write_text('\n'.join(bad) + '\n')
    assert f"data row 100 (file line {line_100}), column 't': duplicate time 0.99 s (same as data row 99)" \
        in _error(f, block_lines)
    bad = list(text)
    bad[rows[99]] = '1.00,1.5,inf,0'
    f.write_text('\n'.join(bad) + '\n')
    assert f"data row 100 (file line {line_100}), column 'engine_torque': inf is not finite" \
        in _error(f, block_lines)


def test_a_decrease_at_a_block_border_is_found(tmp_path):
    """The increase is checked from the previous block's last row on."""
    f = tmp_path / 'engine_pulses.csv'
    t = np.arange(1, 101) * 1e-3
    t[50] = t[49] - 1e-4
    f.write_text('t\n' + '\n'.join(f'{x:.6f}' for x in t) + '\n')
    s = TableStream(f, ('t',), ranges={'t': TIME_RANGE}, increasing='t', block_lines=50)
    with pytest.raises(DatasetError, match=r"data row 51 \(file line 52\), column 't': time 0.0499 s is "
                                           r"before the previous row's 0.05 s"):
        list(s.blocks())


def test_only_blank_rows_after_the_header_is_refused(tmp_path):
    f = tmp_path / 'wheel_pulses.csv'
    f.write_text('t\n\n  \n# nothing\n')
    with pytest.raises(DatasetError, match='no data rows after the header'):
        list(TableStream(f, ('t',), block_lines=2).blocks())
