"""Whole-or-nothing result folders and files.

Every command that writes results (``generate``, ``replay``, ``evaluate``,
``tune``, ``demo``, ``bench``) writes into a temporary folder *beside* the
target and renames it into place only when everything is written::

    check_target(args.out, force=args.force)       # before any computation
    ...                                            # compute
    with ResultDir(args.out, command='replay', force=args.force) as tmp:
        (tmp / 'summary.json').write_text(...)     # write everything into tmp

Rules
-----
- The target is a folder. A file of that name is refused (naming it).
- An existing folder that a backlash command wrote (it holds the marker file
  :data:`MARKER`) is replaced **as a whole**: nothing of the previous run
  survives beside the new results (no stale PNG, no old ``truth.csv``).
- Any other non-empty folder is refused unless ``force=True`` (``--force``):
  a mistyped ``--out ~`` must not delete a home folder.
- On an exception, Ctrl-C (KeyboardInterrupt) or SystemExit (SIGTERM when
  the CLI runs under :func:`backlash_common.cli.run_main`) the temporary
  folder is removed and the previous result stays untouched. A process
  killed outright (SIGKILL) leaves only a hidden ``.NAME.partial-PID-*``
  folder beside the target, never a half target; the next run removes such
  folders whose process is gone.

:func:`atomic_write` does the same for a single file (write ``NAME.part``,
then ``os.replace``).
"""
from __future__ import annotations

import datetime
import json
import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path
from typing import Optional, Union

__all__ = ['MARKER', 'ResultDir', 'OutputError', 'check_target', 'check_file_target', 'temp_beside', 'write_files',
           'atomic_write']

#: file that marks a folder as a backlash result (command, time, argv)
MARKER = '.backlash-result.json'

PathLike = Union[str, os.PathLike]


class OutputError(ValueError):
    """An output target cannot be written (names the path and the reason)."""


def check_target(target: PathLike, force: bool = False, option: str = '--out') -> Path:
    """Refuse a target folder that cannot be replaced, before any work is done.

    Parameters
    ----------
    target : path-like
        The result folder.
    force : bool
        Allow replacing a non-empty folder that no backlash command wrote.
    option : str
        Name of the CLI option, for the message.

    Returns
    -------
    Path
        The target.

    Raises
    ------
    OutputError
        The target is a file, or a non-empty foreign folder without ``force``,
        or its parent cannot be created.
    """
    path = Path(target)
    if path.exists() or path.is_symlink():
        if not path.is_dir():
            raise OutputError(f'{option} {path}: exists and is not a folder (a result is a '
                              'folder; remove the file or choose another path)')
        if not force and not (path / MARKER).is_file() and any(path.iterdir()):
            raise OutputError(f'{option} {path}: folder exists, is not empty and was not written '
                              'by a backlash command; choose another path or pass --force to '
                              'replace it as a whole')
    parent = path.parent
    if parent.exists() and not parent.is_dir():
        raise OutputError(f'{option} {path}: parent {parent} is not a folder')
    return path


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _clean_stale(parent: Path, name: str) -> None:
    """Remove partial folders of earlier runs whose process is gone."""
    prefix = f'.{name}.partial-'
    try:
        entries = list(parent.iterdir())
    except OSError:
        return
    for entry in entries:
        if not entry.name.startswith(prefix):
            continue
        try:
            pid = int(entry.name[len(prefix):].split('-', 1)[0])
        except ValueError:
            continue
        if pid != os.getpid() and not _pid_alive(pid):
            shutil.rmtree(entry, ignore_errors=True)


class ResultDir:
    """Context manager: a temporary folder renamed onto ``target`` on success.

    Parameters
    ----------
    target : path-like
        The result folder to create or replace as a whole.
    command : str
        Name of the command, stored in the marker file.
    force : bool
        Replace a non-empty folder that no backlash command wrote.
    option : str
        CLI option naming the target, for messages.
    keep : sequence of str
        Names of entries of the previous result to carry over into the new
        one before it is filled (``bench --only`` keeps the other suites'
        files); everything else of the previous result is dropped.

    Attributes
    ----------
    path : Path
        The temporary folder (valid inside the ``with`` block).
    target : Path
        The final folder.
    """

    def __init__(self, target: PathLike, command: str, force: bool = False,
                 option: str = '--out', keep=()):
        self.target = Path(target)
        self.command = command
        self.force = force
        self.option = option
        self.keep = tuple(keep)
        self.path: Optional[Path] = None

    def __enter__(self) -> Path:
        check_target(self.target, self.force, self.option)
        parent = self.target.parent
        parent.mkdir(parents=True, exist_ok=True)
        _clean_stale(parent, self.target.name)
        # SIGINT/SIGTERM are held while the folder is made: a signal between mkdtemp and
        # the end of __enter__ (where __exit__ would not run) left it behind (seen in CI);
        # a held signal's handler raises when the mask is restored, inside the outer try
        self.path = None
        try:
            mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
            try:
                self.path = Path(tempfile.mkdtemp(prefix=f'.{self.target.name}.partial-{os.getpid()}-',
                                                  dir=parent))
                umask = os.umask(0)
                os.umask(umask)
                os.chmod(self.path, 0o777 & ~umask)  # mkdtemp makes it 0700; a result is not private
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            for name in self.keep:
                src = self.target / name
                if src.is_file():
                    shutil.copy2(src, self.path / name)
        except BaseException:
            if self.path is not None:
                shutil.rmtree(self.path, ignore_errors=True)
            raise
        return self.path

    def __exit__(self, exc_type, exc, tb) -> bool:
        assert self.path is not None
        if exc_type is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            return False
        try:
            self._commit()
        except BaseException:
            shutil.rmtree(self.path, ignore_errors=True)
            raise
        return False

    def _commit(self) -> None:
        marker = {'command': self.command, 'written_utc': datetime.datetime.now(
            datetime.timezone.utc).isoformat(timespec='seconds'), 'argv': sys.argv}
        (self.path / MARKER).write_text(json.dumps(marker, indent=2) + '\n')
        check_target(self.target, self.force, self.option)  # it may have changed meanwhile
        old = None
        if self.target.exists():
            old = self.target.with_name(f'.{self.target.name}.old-{os.getpid()}')
            if old.exists():
                shutil.rmtree(old)
            os.rename(self.target, old)
        try:
            os.rename(self.path, self.target)
        except BaseException:
            if old is not None:
                os.rename(old, self.target)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def check_file_target(path: PathLike, option: str, example: str = '') -> Path:
    """Refuse, before any computation, an output *file* path that cannot be written.

    Parameters
    ----------
    path : path-like
        The file to write.
    option : str
        The command-line option that gave it (named in the message).
    example : str
        A file name to suggest when ``path`` is a folder.

    Raises
    ------
    OutputError
        ``path`` is an existing folder, or its nearest existing parent is not a folder.
    """
    out = Path(path)
    if out.is_dir():
        hint = f' (e.g. {out / example})' if example else ''
        raise OutputError(f'{option} {out}: is a folder; give a file path{hint}')
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f'{option} {out}: {parent} is not a folder')
    return out


def temp_beside(path: Path) -> Path:
    """A temporary name beside ``path`` that keeps its suffix (matplotlib picks the format by it)."""
    return path.with_name(f'.{path.stem}.part-{os.getpid()}{path.suffix}')


def write_files(files: list) -> None:
    """Write [(path, writer)] whole or not at all: ``writer(tmp_path)`` each, then rename all.

    On any failure, Ctrl-C or SIGTERM the temporary files (:func:`temp_beside`) are removed and the
    targets stay untouched. The first file is renamed last (a command's summary after its plots).
    """
    temps = []
    try:
        for path, writer in files:
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = temp_beside(path)
            temps.append((tmp, path))
            writer(tmp)
        for tmp, path in reversed(temps):
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in temps:
            tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: PathLike, data: Union[str, bytes]) -> Path:
    """Write a file whole or not at all (``NAME.part`` then ``os.replace``).

    Parameters
    ----------
    path : path-like
        The file to write; its folder is created.
    data : str or bytes
        Content.

    Returns
    -------
    Path
        The file written.
    """
    out = Path(path)
    if out.is_dir():
        raise OutputError(f'{out}: is a folder, expected a file path')
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + '.part')
    try:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data)
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return out


def add_out_options(parser, default: str, note: str = '') -> None:
    """``--out DIR`` (a result folder replaced as a whole) and ``--force``, as every command that writes one has.

    ``note``: more about the folder for the help (e.g. ``'see --only'``).
    """
    extra = f', {note}' if note else ''
    parser.add_argument('--out', type=Path, default=Path(default),
                        help=f'result folder (replaced as a whole{extra}; default {default})')
    parser.add_argument('--force', action='store_true',
                        help='replace --out even if it is a non-empty folder no backlash command wrote')
