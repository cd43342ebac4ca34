"""rosbag2 bags of the graph's topics, written and read with the ``rosbags`` library (ROS-free).

- :func:`project_typestore` -- the Jazzy message types plus ``backlash_msgs`` (from its ``.msg`` files);
- :class:`BagWriter` -- a rosbag2 bag (MCAP by default, sqlite3 on request) with every message
  definition embedded (MCAP: ``ros2msg`` schemas, so Foxglove and ``ros2 bag`` read it), fed with
  serialized (CDR) messages as a ``raw=True`` subscription delivers them; :meth:`BagWriter.flush`
  makes what was written so far durable (MCAP: closes the open chunk; sqlite3: commits);
- :func:`open_bag` -> :class:`BagReader` -- a bag folder (or its one ``.mcap`` / ``.db3`` file), its
  topics checked against what the caller needs (a missing topic is named), messages deserialized with
  the definitions the bag itself carries. A bag without ``metadata.yaml`` (the recorder was killed) is
  read up to its last complete chunk (MCAP) or its last commit (sqlite3), and says so
  (:attr:`BagReader.recovered`); a file that is not a bag, or a corrupt one, raises :class:`BagError`
  naming the file.

Timestamps are ns (int) on the recorder's clock (the receive time; on simulated time in lockstep).
"""
from __future__ import annotations

import os
import sqlite3
import struct
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, NamedTuple, Optional, Sequence, Tuple

__all__ = ['BagError', 'BagWriter', 'BagReader', 'open_bag', 'project_typestore', 'msg_definitions',
           'STORAGES', 'is_bag']

#: storage plugins: CLI name -> file suffix
STORAGES = {'mcap': '.mcap', 'sqlite3': '.db3'}


class BagError(ValueError):
    """A bag is missing, corrupt, or lacks what the caller needs; the message names the file or topic."""


def _msg_dirs() -> List[Path]:
    """Folders that may hold ``backlash_msgs/msg/*.msg``: the ament prefixes, then the source tree."""
    out = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            out.append(Path(prefix) / 'share' / 'backlash_msgs' / 'msg')
    here = Path(__file__).resolve()
    for parent in here.parents:
        cand = parent / 'src' / 'backlash_msgs' / 'msg'
        if cand.is_dir():
            out.append(cand)
            break
    return out


def msg_definitions(folder: Optional[Path] = None) -> Dict[str, str]:
    """``{'backlash_msgs/msg/Name': text}`` of every ``.msg`` file of backlash_msgs.

    Raises
    ------
    BagError
        No folder with the definitions was found (the folders looked in are named).
    """
    dirs = [Path(folder)] if folder is not None else _msg_dirs()
    for d in dirs:
        files = sorted(d.glob('*.msg')) if d.is_dir() else []
        if files:
            return {f'backlash_msgs/msg/{f.stem}': f.read_text() for f in files}
    raise BagError('the backlash_msgs message definitions (*.msg) were not found in '
                   + ', '.join(str(d) for d in dirs))


def project_typestore(folder: Optional[Path] = None):
    """A rosbags typestore of ROS 2 Jazzy plus the ``backlash_msgs`` types."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in msg_definitions(folder).items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def is_bag(path: Path) -> bool:
    """Whether ``path`` looks like a rosbag2 bag: a folder with ``metadata.yaml`` or ``.mcap`` / ``.db3``
    files, or one such file."""
    path = Path(path)
    if path.is_file():
        return path.suffix in STORAGES.values()
    if path.is_dir():
        return (path / 'metadata.yaml').is_file() or any(
            p.suffix in STORAGES.values() for p in path.iterdir())
    return False


class BagWriter:
    """A rosbag2 bag being written (see the module docstring).

    Parameters
    ----------
    path : Path
        The bag folder; must not exist (rosbag2's rule: a bag is never overwritten).
    storage : str
        ``'mcap'`` (default) or ``'sqlite3'``.
    typestore : Typestore, optional
        Where the definitions of the topics' types come from (default :func:`project_typestore`).
    """

    def __init__(self, path: Path, storage: str = 'mcap', typestore=None):
        from rosbags.rosbag2 import StoragePlugin, Writer
        if storage not in STORAGES:
            raise BagError(f'storage {storage!r}: not one of {", ".join(STORAGES)}')
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path}: exists already (a bag is never overwritten; choose another folder)')
        self.storage = storage
        self.typestore = typestore if typestore is not None else project_typestore()
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self._writer = Writer(self.path, version=9, storage_plugin=plugin)
        self._writer.open()
        self._conns: Dict[str, object] = {}
        self.counts: Dict[str, int] = {}
        self.bytes = 0
        self.closed = False

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register ``topic`` with its type (``'pkg/msg/Name'``); its definition is embedded."""
        if topic in self._conns:
            return
        try:
            self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
        except Exception as exc:  # rosbags raises its own types for an unknown type
            raise BagError(f'topic {topic}: type {msgtype!r} cannot be recorded ({exc})') from None
        self.counts[topic] = 0

    def write(self, topic: str, t_ns: int, data: bytes) -> None:
        """One serialized (CDR) message of a registered topic, stamped ``t_ns`` (ns)."""
        self._writer.write(self._conns[topic], int(t_ns), data)
        self.counts[topic] += 1
        self.bytes += len(data)

    def write_msg(self, topic: str, t_ns: int, msg, msgtype: str) -> None:
        """A rosbags message object (tests, converters): serialized here, then :meth:`write`."""
        self.add_topic(topic, msgtype)
        self.write(topic, t_ns, bytes(self.typestore.serialize_cdr(msg, msgtype)))

    def flush(self) -> None:
        """Make everything written so far durable: a killed process then loses nothing before it.

        MCAP: the open chunk is closed and the file flushed; sqlite3: the transaction is committed.
        (Uses the storage objects of rosbags 0.11, pinned in requirements/base.txt; a test checks it.)
        """
        st = getattr(self._writer, 'storage', None)
        if st is None or self.closed:
            return
        if hasattr(st, 'close_chunk'):
            if st.chunk.bio.tell():
                st.close_chunk()
            st.bio.flush()
        elif hasattr(st, 'conn'):
            st.conn.commit()

    def close(self) -> None:
        """Finish the bag: the MCAP summary and footer, ``metadata.yaml``."""
        if not self.closed:
            self.closed = True
            self._writer.close()

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class BagMessage(NamedTuple):
    topic: str
    t_ns: int
    msg: object


class BagReader:
    """The messages of a bag (see :func:`open_bag`).

    Attributes
    ----------
    path : Path
        The bag folder.
    topics : dict
        ``topic -> (msgtype, message count)``.
    recovered : str
        Empty for a cleanly closed bag; else how it was read (e.g. ``'no metadata.yaml: read up to the
        last complete chunk'``).
    """

    def __init__(self, path: Path, topics: Dict[str, Tuple[str, int]], typestore, source, recovered: str = ''):
        self.path = path
        self.topics = topics
        self.typestore = typestore
        self._source = source
        self.recovered = recovered

    def require(self, needed: Sequence[str], what: str = 'this') -> None:
        """Raise :class:`BagError` naming every topic of ``needed`` the bag lacks or holds no message of."""
        missing = [t for t in needed if self.topics.get(t, ('', 0))[1] == 0]
        if missing:
            have = ', '.join(f'{t} ({n})' for t, (_, n) in sorted(self.topics.items())) or 'none'
            raise BagError(f'{self.path}: {what} needs the topic(s) {", ".join(missing)}, which the bag '
                           f'lacks or holds no message of (topics in the bag, with message counts: {have})')

    def raw_messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[Tuple[str, int, bytes, str]]:
        """``(topic, t_ns, serialized data, msgtype)`` of ``topics`` (default all), in timestamp order."""
        want = set(self.topics) if topics is None else set(topics)
        yield from self._source(want)

    @property
    def start_ns(self) -> Optional[int]:
        """Timestamp of the first message (ns), None for an empty bag."""
        for _, t, _, _ in self._source(set(self.topics)):
            return t
        return None

    def messages(self, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
        """The messages of ``topics`` (default all), deserialized, in the order of their timestamps."""
        want = set(self.topics) if topics is None else set(topics)
        for topic, t_ns, raw, msgtype in self._source(want):
            try:
                msg = self.typestore.deserialize_cdr(raw, msgtype)
            except Exception as exc:  # a corrupt message: name where it is
                raise BagError(f'{self.path}: a message of {topic} at t = {t_ns} ns cannot be decoded '
                               f'({type(exc).__name__}: {exc})') from None
            yield BagMessage(topic, t_ns, msg)


def _store_from_defs(defs: Dict[str, Tuple[str, str]]):
    """A typestore for a bag: Jazzy plus backlash_msgs, plus the bag's own definitions of any other
    type (``msgtype -> (encoding, text)``; MCAP's ``ros2msg`` text: the type's own part is the text before
    the first ``====`` separator line)."""
    from rosbags.typesys import get_types_from_msg
    store = project_typestore()
    extra = {}
    for msgtype, (enc, text) in defs.items():
        if msgtype in store.fielddefs or enc not in ('ros2msg', 'msg') or not text:
            continue
        own = text.split('\n' + '=' * 80 + '\n')[0]
        try:
            extra.update(get_types_from_msg(own, msgtype))
        except Exception:  # noqa: BLE001 - a definition rosbags cannot parse: its messages will not decode
            continue
    if extra:
        try:
            store.register(extra)
        except Exception:  # noqa: BLE001 - dependencies missing: those topics will not decode
            pass
    return store


def _files(path: Path) -> Tuple[Path, List[Path]]:
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag (folder or file)')
    if path.is_file():
        if path.suffix not in STORAGES.values():
            raise BagError(f'{path}: not a rosbag2 file (.mcap or .db3)')
        return path.parent, [path]
    files = sorted(p for p in path.iterdir() if p.suffix in STORAGES.values())
    if not files and not (path / 'metadata.yaml').is_file():
        raise BagError(f'{path}: not a rosbag2 bag (no metadata.yaml, no .mcap or .db3 file)')
    return path, files


def open_bag(path: Path) -> BagReader:
    """Open a bag folder (or one of its files) for reading; see the module docstring.

    Raises
    ------
    BagError
        Not a bag, unreadable or corrupt: the message names the file.
    """
    folder, files = _files(path)
    if (folder / 'metadata.yaml').is_file() and Path(path).is_dir():
        return _open_closed(folder)
    if not files:
        raise BagError(f'{folder}: metadata.yaml names no storage file that exists')
    if len(files) > 1:
        raise BagError(f'{folder}: {len(files)} storage files and no metadata.yaml: cannot tell their order')
    f = files[0]
    if f.suffix == '.mcap':
        return _open_mcap_stream(folder, f)
    return _open_sqlite(folder, f)


def _open_closed(folder: Path) -> BagReader:
    from rosbags.rosbag2 import Reader
    reader = Reader(folder)
    try:
        reader.open()
    except Exception as exc:  # rosbags' ReaderError and friends
        files = [p for p in folder.iterdir() if p.suffix in STORAGES.values()]
        if len(files) == 1:   # metadata present but the storage file is damaged: read what is readable
            f = files[0]
            rd = _open_mcap_stream(folder, f) if f.suffix == '.mcap' else _open_sqlite(folder, f)
            rd.recovered = f'{exc}; ' + rd.recovered
            return rd
        raise BagError(f'{folder}: cannot be read as a rosbag2 bag ({exc})') from None
    topics: Dict[str, Tuple[str, int]] = {}
    defs = {}
    for c in reader.connections:
        topics[c.topic] = (c.msgtype, topics.get(c.topic, (c.msgtype, 0))[1] + c.msgcount)
        defs[c.msgtype] = ('ros2msg', getattr(c.msgdef, 'data', '') or '')
    store = _store_from_defs(defs)

    def source(want):
        conns = [c for c in reader.connections if c.topic in want]
        try:
            for c, t, raw in reader.messages(connections=conns):
                yield c.topic, t, raw, c.msgtype
        except Exception as exc:  # noqa: BLE001 - a damaged chunk in the middle
            raise BagError(f'{folder}: the bag is damaged ({type(exc).__name__}: {exc})') from None
    return BagReader(folder, topics, store, source)


def _open_mcap_stream(folder: Path, f: Path) -> BagReader:
    """An MCAP file without its summary (or with a damaged one): records read in order until the
    first incomplete one."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    schemas, channels = {}, {}
    msgs: List[Tuple[int, int, bytes]] = []
    note = ''
    try:
        with open(f, 'rb') as fh:
            for rec in StreamReader(fh, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    msgs.append((rec.log_time, rec.channel_id, rec.data))
    except (McapError, EOFError, ValueError, OSError, IndexError, struct.error) as exc:
        note = f'truncated after {len(msgs)} messages ({type(exc).__name__})'
    except Exception as exc:  # noqa: BLE001 - zstd/lz4 errors of a cut chunk
        note = f'truncated after {len(msgs)} messages ({type(exc).__name__})'
    if not channels:
        raise BagError(f'{f}: no complete MCAP chunk (no channel record): nothing to read'
                       + (f' ({note})' if note else ''))
    defs = {s.name: (s.encoding, s.data.decode('utf-8', 'replace')) for s in schemas.values()}
    store = _store_from_defs(defs)
    ch_type = {cid: (c.topic, schemas[c.schema_id].name if c.schema_id in schemas else '') for cid, c in
               channels.items()}
    topics: Dict[str, Tuple[str, int]] = {}
    for topic, msgtype in ch_type.values():
        topics.setdefault(topic, (msgtype, 0))
    for _, cid, _ in msgs:
        if cid in ch_type:
            topic, msgtype = ch_type[cid]
            topics[topic] = (msgtype, topics[topic][1] + 1)
    msgs.sort(key=lambda m: m[0])

    def source(want):
        for t, cid, data in msgs:
            topic, msgtype = ch_type.get(cid, ('', ''))
            if topic in want:
                yield topic, t, data, msgtype
    why = 'no metadata.yaml (the recorder did not close it)' if not (folder / 'metadata.yaml').is_file() \
        else 'the MCAP summary is missing'
    return BagReader(folder, topics, store, source,
                     f'{why}: read up to its last complete chunk' + (f', {note}' if note else ''))


def _open_sqlite(folder: Path, f: Path) -> BagReader:
    """A sqlite3 bag without metadata.yaml: the committed rows of its tables."""
    try:
        con = sqlite3.connect(f'file:{f}?mode=ro', uri=True)
        rows = con.execute('SELECT id, name, type FROM topics').fetchall()
        try:
            defs = {t: (enc, text) for t, enc, text in
                    con.execute('SELECT topic_type, encoding, encoded_message_definition FROM message_definitions')}
        except sqlite3.Error:
            defs = {}
        counts = dict(con.execute('SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id').fetchall())
    except sqlite3.Error as exc:
        raise BagError(f'{f}: not a readable rosbag2 sqlite3 file ({exc})') from None
    store = _store_from_defs(defs)
    by_id = {i: (name, typ) for i, name, typ in rows}
    topics = {name: (typ, counts.get(i, 0)) for i, (name, typ) in by_id.items()}

    def source(want):
        ids = [i for i, (name, _) in by_id.items() if name in want]
        if not ids:
            return
        q = (f'SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({",".join("?" * len(ids))}) '
             'ORDER BY timestamp, id')
        for tid, t, data in con.execute(q, ids):
            name, typ = by_id[tid]
            yield name, t, bytes(data), typ
    return BagReader(folder, topics, store, source,
                     'no metadata.yaml (the recorder did not close it): read its committed messages')
