"""YAML loading with YAML 1.2 numbers.

PyYAML follows YAML 1.1, where ``1e4`` or ``2e-6`` (no dot, or no sign in
the exponent) are strings. Parameter files are written by people who type
numbers the usual way, so this loader resolves every float spelling that
YAML 1.2 (and Python) accept.
"""
from __future__ import annotations

import re

import yaml

__all__ = ['safe_load']


class _Loader(yaml.SafeLoader):
    """SafeLoader with the YAML 1.2 float resolver."""


_FLOAT = re.compile(r'''^(?:
     [-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$''', re.X)

_Loader.yaml_implicit_resolvers = {k: [r for r in v if r[0] != 'tag:yaml.org,2002:float']
                                   for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver('tag:yaml.org,2002:float', _FLOAT, list('-+0123456789.'))


def safe_load(text: str):
    """Parse YAML text like ``yaml.safe_load``, with YAML 1.2 floats."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
