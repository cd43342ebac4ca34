"""Helpers of the estimator nodes: parameter dataclasses as ROS parameters,
time-synchronising the two angle streams."""
from __future__ import annotations

import dataclasses
from typing import Optional

from powertrain_sim.nodes.common import declare, time_to_ns

__all__ = ['declare_dataclass', 'AnglePairs']


def declare_dataclass(node, cls, prefix: str):
    """Declare every field of a parameter dataclass as ``prefix.field``.

    Returns the validated dataclass (ValueError names ``prefix.field``).
    """
    values = {}
    for f in dataclasses.fields(cls):
        spec = cls.SPEC.get(f.name)
        desc = spec.description if spec else f.name
        values[f.name] = declare(node, f'{prefix}.{f.name}', f.default, desc)
    return cls.from_mapping(values, source=f'parameters {prefix}.*')


class AnglePairs:
    """Pairs engine and wheel AngleEstimate messages with equal stamps.

    Messages of one stream are kept until the other stream reaches the same
    stamp; a stamp that one stream skips is dropped (counted) when the
    other has moved past it.
    """

    def __init__(self, limit: int = 60000):
        self.engine: dict = {}
        self.wheel: dict = {}
        self.limit = limit
        self.unpaired = 0
        self.last_ns = -1

    def add(self, which: str, msg) -> list:
        """Add a message; returns the completed (t_ns, engine, wheel) pairs in time order."""
        t = time_to_ns(msg.header.stamp)
        if t <= self.last_ns:
            self.unpaired += 1
            return []
        (self.engine if which == 'engine' else self.wheel)[t] = msg
        out = []
        for t_ns in sorted(set(self.engine) & set(self.wheel)):
            out.append((t_ns, self.engine.pop(t_ns), self.wheel.pop(t_ns)))
            self.last_ns = t_ns
        if out:
            for store in (self.engine, self.wheel):
                for old in [k for k in store if k <= self.last_ns]:
                    del store[old]
                    self.unpaired += 1
        for store in (self.engine, self.wheel):
            while len(store) > self.limit:
                del store[min(store)]
                self.unpaired += 1
        return out
