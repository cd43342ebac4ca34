"""YAML loading with YAML 1.2 numbers and parse errors that name the file.

PyYAML follows YAML 1.1, where ``1e4`` or ``2e-6`` (no dot, or no sign in
the exponent) are strings. Parameter files are written by people who type
numbers the usual way, so this loader resolves every float spelling that
YAML 1.2 (and Python) accept.

A file that is not valid YAML raises :class:`YamlError` -- a ValueError
(what the command-line tools and nodes report as one line) that is also a
``yaml.YAMLError`` (what older callers catch) -- whose message names the
file, the line and the column (1-based, as an editor shows them), e.g.
``config/estimator.yaml: line 3, column 9: not valid YAML: expected ',' or
']', but got ':'``.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Optional

import yaml

__all__ = ['safe_load', 'load_yaml_file', 'YamlError', 'describe_yaml_error']


class YamlError(ValueError, yaml.YAMLError):
    """A YAML text or file cannot be read or parsed.

    The message names the source (file), and for a parse error the line and
    column (1-based). ``line`` and ``column`` hold them (None when unknown).
    """

    def __init__(self, message: str, line: Optional[int] = None, column: Optional[int] = None):
        super().__init__(message)
        self.line = line
        self.column = column


class _Loader(yaml.SafeLoader):
    """SafeLoader with the YAML 1.2 float resolver; a key given twice is an error.

    (PyYAML keeps the last of two equal keys silently: two ``alpha:`` lines
    in a vehicle file would quietly drop the first.)
    """

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = {}
            for key_node, _ in node.value:
                if key_node.tag == 'tag:yaml.org,2002:merge' or not isinstance(key_node, yaml.ScalarNode):
                    continue
                key = (key_node.tag, key_node.value)
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f'the key {key_node.value!r} appears twice (first on line '
                        f'{seen[key].line + 1})', key_node.start_mark)
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


_FLOAT = re.compile(r'''^(?:
     [-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$''', re.X)

_Loader.yaml_implicit_resolvers = {k: [r for r in v if r[0] != 'tag:yaml.org,2002:float']
                                   for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver('tag:yaml.org,2002:float', _FLOAT, list('-+0123456789.'))


def _line_col(text: str, position: int) -> tuple:
    """1-based line and column of a character position in ``text``."""
    before = text[:position]
    return before.count('\n') + 1, position - (before.rfind('\n') + 1) + 1


def describe_yaml_error(exc: BaseException, source: str, text: Optional[str] = None) -> YamlError:
    """A :class:`YamlError` naming ``source``, line and column of a PyYAML error.

    Parameters
    ----------
    exc : Exception
        What ``yaml.load`` raised (a ``yaml.YAMLError``; a RecursionError for
        absurdly deep nesting).
    source : str
        File name (or other origin) to put in the message.
    text : str, optional
        The text parsed (locates a bad character by line and column).
    """
    if isinstance(exc, RecursionError):
        return YamlError(f'{source}: not valid YAML: nested too deeply')
    mark = getattr(exc, 'problem_mark', None) or getattr(exc, 'context_mark', None)
    problem = getattr(exc, 'problem', None)
    context = getattr(exc, 'context', None)
    if isinstance(exc, yaml.reader.ReaderError):
        # a character YAML does not allow (binary data, control characters)
        char = exc.character
        code = char if isinstance(char, int) else ord(char) if isinstance(char, str) and char else -1
        what = f'{exc.reason}: character {code:#04x}'
        if text is not None and isinstance(exc.position, int):
            line, column = _line_col(text, exc.position)
            return YamlError(f'{source}: line {line}, column {column}: not valid YAML: {what} '
                             '(not a text file?)', line, column)
        return YamlError(f'{source}: not valid YAML: {what} (not a text file?)')
    what = ' '.join(str(p) for p in (context, problem) if p) or str(exc).splitlines()[0]
    ctx_mark = getattr(exc, 'context_mark', None)
    if context and ctx_mark is not None and mark is not None and ctx_mark.line != mark.line:
        what = f'{problem} ({context} on line {ctx_mark.line + 1})'
    if mark is None:
        return YamlError(f'{source}: not valid YAML: {what}')
    line, column = mark.line + 1, mark.column + 1
    return YamlError(f'{source}: line {line}, column {column}: not valid YAML: {what}', line, column)


def safe_load(text: str, source: Optional[str] = None, loader: type = _Loader) -> Any:
    """Parse YAML text like ``yaml.safe_load``, with YAML 1.2 floats.

    Parameters
    ----------
    text : str
        The YAML text.
    source : str, optional
        Name of its origin (a file) for error messages; default ``'<yaml>'``.
    loader : type
        A subclass of this module's SafeLoader (default: it), e.g. one that keeps dates as strings.

    Raises
    ------
    YamlError
        On a parse error (a ValueError and a ``yaml.YAMLError``), naming
        ``source``, line and column.
    """
    try:
        return yaml.load(text, Loader=loader)  # noqa: S506 - a SafeLoader subclass
    except (yaml.YAMLError, RecursionError) as exc:
        raise describe_yaml_error(exc, source or '<yaml>', text if isinstance(text, str) else None) \
            from None


def load_yaml_file(path: str | os.PathLike, loader: type = _Loader) -> Any:
    """Read and parse a YAML file (``loader``: as :func:`safe_load`).

    Raises
    ------
    YamlError
        The file cannot be read, is not UTF-8 text, or is not valid YAML; the
        message names the file (and line and column of a parse error).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding='utf-8')
    except UnicodeDecodeError as exc:
        raise YamlError(f'{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})') from None
    except OSError as exc:
        raise YamlError(f'{path}: cannot read ({exc.strerror or exc})') from None
    return safe_load(text, str(path), loader)
