"""Benchmark records: one figure row, the machine, the printed table (ROS-free)."""
from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

__all__ = ['Figure', 'machine_info', 'print_table']


def machine_info() -> dict:
    """Where the figures were measured."""
    cpu = platform.processor() or ''
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return {'cpu': cpu, 'cores': os.cpu_count(), 'python': platform.python_version(),
            'platform': platform.platform(), 'date': time.strftime('%Y-%m-%d %H:%M:%S %Z')}


def Figure(name: str, value: float, target: Optional[str], ok: Optional[bool], unit: str = '') -> dict:
    """One row of the benchmark table."""
    return {'figure': name, 'value': value, 'unit': unit, 'target': target, 'ok': ok}


def print_table(results: Sequence[dict], stream=sys.stdout) -> None:
    """Print every figure of every benchmark."""
    rows = [('benchmark', 'figure', 'value', 'target', 'ok')]
    for res in results:
        for f in res.get('figures', []):
            value = f['value']
            text = 'n/a' if value is None else (f'{value:.4g}' if isinstance(value, float) else str(value))
            if f.get('unit'):
                text += ' ' + f['unit']
            ok = '' if f['ok'] is None else ('PASS' if f['ok'] else 'MISS')
            rows.append((res['benchmark'], f['figure'], text, f['target'] or '', ok))
    widths = [max(len(str(r[k])) for r in rows) for k in range(5)]
    for n, r in enumerate(rows):
        stream.write('  '.join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip() + '\n')
        if n == 0:
            stream.write('  '.join('-' * w for w in widths) + '\n')
