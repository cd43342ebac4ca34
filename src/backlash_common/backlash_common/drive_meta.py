"""``drive.yaml``: the metadata of one drive of a fleet (ROS-free).

A raw pulse data set (SPEC section 3) may carry a small ``drive.yaml``
beside its CSV files, saying which vehicle drove it and when, so that a
batch of drives can be put on a trend per vehicle
(:mod:`backlash_estimator.batch`, written by :mod:`powertrain_sim.fleet`)::

    vehicle_id: veh001        # required: letters, digits, '.', '_', '-' (1-64 characters)
    date: 2025-03-14          # required: ISO 8601 date, or date and time (2025-03-14T08:30:00)
    alpha_true: 0.0301        # optional, rad (simulations only, like truth.csv), within (0, 0.5]
    odometer_km: 1234.5       # optional, km, within [0, 5e6]

The file comes from outside (a logger, a person, another tool): it is
validated completely, and every problem raises :class:`DriveMetaError` (a
ValueError; the command-line tools make it exit code 2 or an ``error`` row)
whose message names the file and the key. Unknown keys are refused (a
misspelt ``odometer`` would otherwise be dropped silently).
"""
from __future__ import annotations

import dataclasses
import datetime
import difflib
import math
import os
import re
from pathlib import Path
from typing import Any, Mapping, Optional, Union

import yaml

from .yamlio import YamlError, _Loader, load_yaml_file


class _MetaLoader(_Loader):
    """The project's YAML 1.2 loader, but a date stays text: it is parsed here, with the key in the message
    (PyYAML's own date constructor raises a bare ValueError for ``2025-13-01``)."""


_MetaLoader.yaml_implicit_resolvers = {k: [r for r in v if r[0] != 'tag:yaml.org,2002:timestamp']
                                       for k, v in _Loader.yaml_implicit_resolvers.items()}

__all__ = ['DRIVE_META_FILE', 'DriveMeta', 'DriveMetaError', 'validate_drive_meta', 'load_drive_meta',
           'find_drive_meta', 'drive_meta_text', 'ALPHA_RANGE', 'ODOMETER_RANGE', 'YEAR_RANGE']

#: name of the metadata file inside a data-set folder
DRIVE_META_FILE = 'drive.yaml'
#: accepted alpha_true (rad): (lo, hi], the vehicle file's range without 0
ALPHA_RANGE = (0.0, 0.5)
#: accepted odometer_km (km): [lo, hi]
ODOMETER_RANGE = (0.0, 5e6)
#: accepted years of ``date`` (a drive of 1970 or 2200 is a wrong clock or a typo)
YEAR_RANGE = (1990, 2100)

_ID = re.compile(r'^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$')
_KEYS = ('vehicle_id', 'date', 'alpha_true', 'odometer_km')
_REQUIRED = ('vehicle_id', 'date')

PathLike = Union[str, os.PathLike]


class DriveMetaError(ValueError):
    """A ``drive.yaml`` is missing, unreadable or invalid (the message names the file and key)."""


@dataclasses.dataclass(frozen=True)
class DriveMeta:
    """The validated content of a ``drive.yaml``.

    Attributes
    ----------
    vehicle_id : str
        Vehicle the drive belongs to.
    date : datetime.date or datetime.datetime
        When it was driven (a datetime when the file gives a time).
    alpha_true : float or None
        True half backlash gap (rad), simulations only.
    odometer_km : float or None
        Odometer reading (km).
    source : str
        The file read (for messages).
    """

    vehicle_id: str
    date: Union[datetime.date, datetime.datetime]
    alpha_true: Optional[float] = None
    odometer_km: Optional[float] = None
    source: str = dataclasses.field(default=DRIVE_META_FILE, compare=False)

    @property
    def date_iso(self) -> str:
        """``date`` in ISO 8601 (``2025-03-14`` or ``2025-03-14T08:30:00``)."""
        return self.date.isoformat()

    @property
    def when(self) -> datetime.datetime:
        """``date`` as a datetime (midnight for a plain date), for sorting and plotting."""
        if isinstance(self.date, datetime.datetime):
            return self.date.replace(tzinfo=None)
        return datetime.datetime(self.date.year, self.date.month, self.date.day)

    def as_dict(self) -> dict:
        """The YAML-ready mapping (optional keys only when set)."""
        out: dict = {'vehicle_id': self.vehicle_id, 'date': self.date_iso}
        if self.alpha_true is not None:
            out['alpha_true'] = self.alpha_true
        if self.odometer_km is not None:
            out['odometer_km'] = self.odometer_km
        return out


def _number(src: str, key: str, value: Any, lo: float, hi: float, unit: str, lo_open: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DriveMetaError(f'{src}: key {key!r}: must be a number ({unit}), got {value!r}')
    x = float(value)
    low_ok = x > lo if lo_open else x >= lo
    if not (math.isfinite(x) and low_ok and x <= hi):
        raise DriveMetaError(f'{src}: key {key!r}: must be a finite number within '
                             f'{"(" if lo_open else "["}{lo:g}, {hi:g}] {unit}, got {value!r}')
    return x


def _date(src: str, value: Any) -> Union[datetime.date, datetime.datetime]:
    if isinstance(value, (datetime.date, datetime.datetime)):   # from a caller's mapping
        d = value
    elif isinstance(value, str):
        text = value.strip()
        try:
            d = (datetime.datetime.fromisoformat(text) if 'T' in text or ' ' in text
                 else datetime.date.fromisoformat(text))
        except ValueError:
            raise DriveMetaError(f'{src}: key \'date\': {value!r} is not an ISO 8601 date '
                                 '(YYYY-MM-DD, or YYYY-MM-DDTHH:MM:SS)') from None
    else:
        raise DriveMetaError(f'{src}: key \'date\': must be an ISO 8601 date (YYYY-MM-DD), got {value!r}')
    if not YEAR_RANGE[0] <= d.year <= YEAR_RANGE[1]:
        raise DriveMetaError(f'{src}: key \'date\': year {d.year} is outside [{YEAR_RANGE[0]}, '
                             f'{YEAR_RANGE[1]}] (a wrong clock?)')
    return d


def validate_drive_meta(data: Any, source: str = DRIVE_META_FILE) -> DriveMeta:
    """Check a parsed ``drive.yaml`` and return it as a :class:`DriveMeta`.

    Parameters
    ----------
    data : any
        What the YAML parser returned.
    source : str
        File name for the messages.

    Raises
    ------
    DriveMetaError
        Not a mapping, a key missing, unknown or of the wrong type or range;
        the message names ``source`` and the key.
    """
    src = str(source)
    if not isinstance(data, Mapping):
        raise DriveMetaError(f'{src}: must be a mapping of {", ".join(_KEYS)}, got '
                             f'{type(data).__name__}')
    for key in data:
        if key not in _KEYS:
            near = difflib.get_close_matches(str(key), _KEYS, n=1)
            hint = f'; did you mean {near[0]!r}?' if near else ''
            raise DriveMetaError(f'{src}: key {key!r}: unknown key (known: {", ".join(_KEYS)}){hint}')
    for key in _REQUIRED:
        if key not in data or data[key] is None:
            raise DriveMetaError(f'{src}: key {key!r}: missing (required: {", ".join(_REQUIRED)})')
    vid = data['vehicle_id']
    if not isinstance(vid, str):
        raise DriveMetaError(f'{src}: key \'vehicle_id\': must be a string, got {vid!r} '
                             f'({type(vid).__name__}; quote it: vehicle_id: "{vid}")')
    if not _ID.match(vid):
        raise DriveMetaError(f'{src}: key \'vehicle_id\': {vid!r} is not 1-64 letters, digits, '
                             "'.', '_' or '-' (starting with a letter or digit)")
    alpha = data.get('alpha_true')
    odo = data.get('odometer_km')
    return DriveMeta(
        vehicle_id=vid, date=_date(src, data['date']),
        alpha_true=None if alpha is None else _number(src, 'alpha_true', alpha, *ALPHA_RANGE, 'rad', True),
        odometer_km=None if odo is None else _number(src, 'odometer_km', odo, *ODOMETER_RANGE, 'km', False),
        source=src)


def load_drive_meta(path: PathLike) -> DriveMeta:
    """Read and validate a ``drive.yaml`` file (or the one in the data-set folder ``path``).

    Raises
    ------
    DriveMetaError
        The file is missing, unreadable, not YAML, or invalid (:func:`validate_drive_meta`).
    """
    p = Path(path)
    if p.is_dir():
        p = p / DRIVE_META_FILE
    if not p.is_file():
        raise DriveMetaError(f'{p}: missing drive metadata file')
    try:
        data = load_yaml_file(p, _MetaLoader)
    except YamlError as exc:
        raise DriveMetaError(str(exc)) from None
    except ValueError as exc:   # a constructor's own check (an explicit !!timestamp tag)
        raise DriveMetaError(f'{p}: not valid YAML: {exc}') from None
    return validate_drive_meta(data, str(p))


def find_drive_meta(folder: PathLike) -> Optional[DriveMeta]:
    """The validated ``drive.yaml`` of a data-set folder, None when it has none.

    Raises
    ------
    DriveMetaError
        The file exists but is invalid.
    """
    p = Path(folder) / DRIVE_META_FILE
    if not (p.exists() or p.is_symlink()):
        return None
    return load_drive_meta(p)


def drive_meta_text(meta: DriveMeta) -> str:
    """The YAML text of ``meta`` (what :func:`load_drive_meta` reads back to an equal value)."""
    return yaml.safe_dump(meta.as_dict(), sort_keys=False)
