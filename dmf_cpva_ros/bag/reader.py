"""Reading rosbag2 bags the way users have them, without rclpy.

Accepted: a bag directory with ``metadata.yaml`` of versions 1 to 9 (storage ``mcap`` or
``sqlite3``, messages or files compressed with zstd), a bare ``.mcap`` / ``.db3`` file, a
``.mcap.zstd`` file, or a directory of such files without ``metadata.yaml`` (topics, types and
counts from the MCAP summary, or from a scan of the file when it has none).  The parsing is
done by ``rosbags.rosbag2.Reader``; this module adds what the project needs on top: type names
normalised to ``pkg/msg/Type`` (old bags say ``pkg/Type``), the recorded QoS profiles as
plain dictionaries, service-event topics told apart, one-line :class:`BagError` messages, and
messages streamed in log-time order (chunk by chunk, never the whole bag in memory).
"""
from contextlib import ExitStack
from dataclasses import dataclass, field
import glob
import heapq
import os
import re
import shutil
import tempfile

import numpy as np

from ..errors import BagError
from .cdr import FLOAT_ARRAY, decode_rows

INF_SEC = 9223372036
INF_NSEC = 854775807
EVENT_SUFFIX = '/_service_event'

def normalise_type(type_name):
    """'pkg/Type' (rosbag2 before Foxy) -> 'pkg/msg/Type'; 'pkg/msg/Type' and
    'pkg/srv/Type_Event' unchanged."""
    parts = type_name.split('/')
    if len(parts) == 2 and all(parts):
        return f'{parts[0]}/msg/{parts[1]}'
    return type_name


def is_service_event(topic, type_name):
    return topic.endswith(EVENT_SUFFIX) or '/srv/' in type_name and type_name.endswith('_Event')


def _duration(d):
    ns = int(d.sec) * 1_000_000_000 + int(d.nsec)
    if ns >= INF_SEC * 1_000_000_000 + INF_NSEC or ns < 0:
        return {'sec': INF_SEC, 'nsec': INF_NSEC}
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_dicts(profiles):
    """rosbags Qos objects -> rosbag2 v9 dictionaries (string policies)."""
    out = []
    for q in profiles or ():
        def name(kind, value):
            return getattr(value, 'name', 'unknown').lower()
        out.append({
            'history': name('history', q.history), 'depth': int(q.depth),
            'reliability': name('reliability', q.reliability),
            'durability': name('durability', q.durability),
            'deadline': _duration(q.deadline), 'lifespan': _duration(q.lifespan),
            'liveliness': name('liveliness', q.liveliness),
            'liveliness_lease_duration': _duration(q.liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(q.avoid_ros_namespace_conventions),
        })
    return out


@dataclass
class Topic:
    """One topic of a bag, as ``ros2 bag info`` lists it."""
    name: str
    type: str
    serialization_format: str = 'cdr'
    count: int = 0
    qos: list = field(default_factory=list)      # offered profiles, rosbag2 v9 dictionaries
    type_hash: str = ''
    schema_encoding: str = ''                    # ros2msg / ros2idl / '' (none in the file)
    schema: str = ''                             # the definition text stored in the file

    @property
    def service_event(self):
        return is_service_event(self.name, self.type)


def _rosbags_error(path, err, storage=''):
    text = (str(err) or type(err).__name__).rstrip('.')
    if 'Profile is not ros2' in text or 'not supported' in text:
        return BagError(f'{path}: not a ROS 2 bag this reader takes ({text})')
    if 'seems to be empty' in text:          # nothing to salvage: no repair to suggest
        empty = re.search(r"File '(.*)' seems to be empty", text)
        return BagError(f'{empty.group(1) if empty else path}: an empty file (0 bytes): '
                        f'nothing was recorded into it')
    kind = 'damaged sqlite3 bag' if storage == 'sqlite3' or path.endswith('.db3') else \
        'damaged MCAP file'
    if kind == 'damaged sqlite3 bag':
        # 'bag repair', which this line suggested, rebuilds MCAP files only and refuses a .db3
        return BagError(f'{path}: {kind} ({text}); it cannot be salvaged here ("dmf-cpva '
                        f'bag repair" rebuilds MCAP files only)')
    if os.path.isdir(path) and not os.path.isfile(os.path.join(path, 'metadata.yaml')):
        kind = 'metadata.yaml is missing and the ' + kind[len('damaged '):] + ' is damaged'
    return BagError(f'{path}: {kind} ({text}); if the recording was interrupted, salvage '
                    f'the intact messages with "dmf-cpva bag repair {path}"')


ROS1_MAGIC = b'#ROSBAG'


def ros1_bag_error(path):
    """The line for a ROS 1 bag (``#ROSBAG V2.0``), which neither the bag reader nor the
    recording readers take."""
    return (f'{path}: a ROS 1 bag, which is not read here; convert it to a ROS 2 bag first '
            f'(rosbags-convert --src {path} --dst NEW_DIR)')


def _tolerant_mcap_storage():
    """What rosbags (0.11) refuses of an MCAP file that describes itself well enough: a schema
    in another encoding (jsonschema, protobuf: a topic of another tool beside the ROS ones)
    ends the whole file with a KeyError, and channel metadata whose offered_qos_profiles are
    not YAML end it as damaged.  Here such a schema reads as no definition (its topic is then
    set aside by its serialization format, or read by the installed definition of its type),
    and unreadable QoS as none recorded (a player offers its defaults).  A header whose
    profile is not ``ros2`` (the plain ``mcap`` writer's default is ``''``) is read on: the
    channels' message encodings decide, as in a ``ros2`` file (cdr read, others set aside).
    Applied once."""
    import threading

    from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat
    from rosbags.rosbag2 import storage_mcap as sm
    from rosbags.rosbag2.errors import ReaderError
    if getattr(sm, '_dmf_cpva_tolerant', False):
        return
    get_msgdef, get_qos = sm.get_msgdef, sm.get_qos
    read_string, header_open = sm.read_string, sm.McapReader._open
    header = threading.local()       # set while a reader reads its header's first string

    def profile_string(bio):
        text = read_string(bio)
        if getattr(header, 'profile_next', False):
            header.profile_next = False
            return 'ros2'            # the header's profile: the channels decide instead
        return text

    def open_any_profile(self):
        header.profile_next = True
        try:
            return header_open(self)
        finally:
            header.profile_next = False
    known = ('ros2msg', 'ros2idl', 'omgidl', '')

    def msgdef(schema):
        if schema is not None and schema.encoding not in known:
            return MessageDefinition(MessageDefinitionFormat.NONE, '')
        return get_msgdef(schema)

    def qos(metadata):
        try:
            return get_qos(metadata)
        except (ReaderError, UnicodeDecodeError, TypeError, AttributeError):
            return []

    sm.get_msgdef, sm.get_qos, sm.read_string = msgdef, qos, profile_string
    sm.McapReader._open = open_any_profile
    sm._dmf_cpva_tolerant = True


class BagReader:
    """Any rosbag2 bag: a directory (with or without ``metadata.yaml``) or a single storage
    file.

    >>> with BagReader('bags/idle_dmf') as bag:
    ...     for topic, type_name, raw, log_ns, _ in bag.messages(['/dmf/speeds']):
    ...         ...

    Attributes: ``topics`` (name -> type), ``topic_info`` (name -> :class:`Topic`),
    ``files``, ``storage_id``, ``message_count``, ``start_ns``, ``end_ns`` (last message),
    ``duration_ns``, ``bag_size``, ``ros_distro``, ``version`` (None without metadata.yaml),
    ``compression``, ``source`` ('metadata.yaml' / 'mcap summary' / 'scan' / ...),
    ``other_topics`` and ``unreadable`` (name -> :class:`Topic` / why: topics in another
    serialization than cdr, set aside; asking :meth:`messages` for one is a BagError).
    """

    def __init__(self, path):
        from rosbags.rosbag2 import Reader
        from rosbags.rosbag2.errors import ReaderError
        _tolerant_mcap_storage()
        self.unreadable, self.other_topics = {}, {}     # topics set aside: why, and their Topic
        self.path = os.path.abspath(str(path))
        if not os.path.exists(self.path):
            raise BagError(f'{self.path}: not a bag directory or file (it does not exist)')
        self._stack = ExitStack()
        self._tmp = None
        self.version = None
        self.compression = ''
        self.files = []
        self._storage = ''
        try:
            if os.path.isdir(self.path):
                if os.path.isfile(os.path.join(self.path, 'metadata.yaml')):
                    other = self._check_metadata()
                    parts = [self.path]
                    self.source = 'metadata.yaml'
                    if other and self._storage == 'mcap':
                        # rosbags refuses a metadata.yaml listing a topic that is not cdr;
                        # its MCAP files describe themselves and are read without it
                        parts = self._storage_files(self.path)
                        self.source = 'mcap summary (metadata.yaml lists topics in ' \
                            'another serialization)'
                else:
                    parts = self._storage_files(self.path)
            else:
                parts = [self._single_file(self.path)]
            self._readers = []
            for p in parts:
                r = Reader(p)
                r.open()
                self._stack.callback(r.close)
                self._readers.append(r)
                for storage in getattr(r.storage, 'storages', None) or [r.storage]:
                    _complete_mcap_index(storage)
                if self.source == 'metadata.yaml':
                    self._check_listed_topics(r)
        except ReaderError as err:
            self.close()
            raise _rosbags_error(self.path, err, self._storage) from None
        except KeyError as err:
            self.close()
            raise BagError(f'{self.path}: not a ROS 2 bag this reader takes (encoding {err} is '
                           f'not supported; expected ros2msg / ros2idl schemas and cdr '
                           f'messages)') from None
        # OverflowError, MemoryError: a damaged record length past 2**63, or past the memory
        # (rosbags reads that many bytes; it was a traceback, or 'out of memory (a shorter
        # --duration ...)'); the index records read here are small in a whole file
        except (OSError, ValueError, TypeError, EOFError, OverflowError, MemoryError) as err:
            self.close()
            if isinstance(err, MemoryError):
                err = ValueError('a record longer than the memory')
            raise _rosbags_error(self.path, err, self._storage) from None
        except BaseException:
            self.close()
            raise
        self._collect()

    # -- opening --------------------------------------------------------------------------------
    def _check_metadata(self):
        import yaml
        meta_path = os.path.join(self.path, 'metadata.yaml')
        try:
            with open(meta_path, encoding='utf-8') as fh:
                meta = yaml.safe_load(fh)
            info = meta['rosbag2_bagfile_information']
            self.version = int(info['version'])
            storage = self._storage = info.get('storage_identifier')
            files = [os.path.basename(str(f)) for f in info.get('relative_file_paths') or []]
            self.files = files
        except yaml.YAMLError as err:
            mark = getattr(err, 'problem_mark', None)
            where = f' at line {mark.line + 1}' if mark is not None else ''
            raise BagError(f'{meta_path}: not a rosbag2 metadata file (not valid YAML{where}: '
                           f'{getattr(err, "problem", None) or "parse error"})') from None
        except UnicodeDecodeError:
            raise BagError(f'{meta_path}: not a rosbag2 metadata file (binary, not UTF-8 '
                           f'YAML text)') from None
        except (KeyError, TypeError, ValueError) as err:
            what = f'no key {err}' if isinstance(err, KeyError) else \
                'expected a mapping rosbag2_bagfile_information with an integer version'
            raise BagError(f'{meta_path}: not a rosbag2 metadata file ({what})') from None
        except OSError as err:
            raise BagError(f'{meta_path}: cannot read ({err.strerror})') from None
        if self.version > 9:
            raise BagError(f'{meta_path}: version {self.version}; this reader knows up to 9 '
                           f'(ROS 2 Jazzy)')
        if storage not in ('mcap', 'sqlite3'):
            raise BagError(f'{meta_path}: storage {storage!r} is not supported; expected mcap '
                           f'or sqlite3')
        if not files:
            # rosbags said 'damaged MCAP file (Invalid bag metadata: 'NoneType' object is not
            # iterable)' and suggested a repair of a file that is intact
            held = [os.path.basename(f) for f in sorted(glob.glob(os.path.join(
                self.path, '*.mcap')) + glob.glob(os.path.join(self.path, '*.db3')), key=_natural)]
            raise BagError(f'{meta_path}: relative_file_paths lists no storage file' + (
                f', but the directory holds {", ".join(held[:5])}; move metadata.yaml aside and '
                f'they are read by their own summary' if held else
                ' (rosbag2 lists one even for an empty bag)'))
        for f in files:
            if not os.path.isfile(os.path.join(self.path, os.path.basename(f))):
                raise BagError(f'{self.path}: {os.path.basename(f)} listed in metadata.yaml '
                               f'is missing')
            kind = _storage_magic(os.path.join(self.path, os.path.basename(f)))
            if kind and {'MCAP': 'mcap', 'SQLite': 'sqlite3'}[kind[0]] != storage:
                # rosbags opened an MCAP file as sqlite3 ('damaged sqlite3 bag (... file is
                # not a database)') and the line suggested a repair
                raise BagError(f'{meta_path}: storage_identifier {storage}, but '
                               f'{os.path.basename(f)} is an {kind[0]} file; move metadata.yaml '
                               f'aside and it is read by its content')
        mode = str(info.get('compression_mode') or '').lower()
        fmt = str(info.get('compression_format') or '')
        if mode and mode != 'none':
            if fmt != 'zstd':
                raise BagError(f'{meta_path}: compression format {fmt!r} is not supported; '
                               f'expected zstd')
            self.compression = f'{fmt} ({mode})'
        return [str(t['topic_metadata'].get('name'))
                for t in info.get('topics_with_message_count') or []
                if isinstance(t, dict) and isinstance(t.get('topic_metadata'), dict)
                and t['topic_metadata'].get('serialization_format', 'cdr') != 'cdr']

    def _check_listed_topics(self, reader):
        """rosbags reads the topics metadata.yaml lists and matches the MCAP files' channels to
        them by name: a channel with messages that metadata.yaml does not list (a topic renamed
        or left out by a tool that rewrote metadata.yaml) was never read, the bag said 'no topic
        /dmf/speeds' and the listed one 'has no messages'.  A BagError naming them."""
        listed = {c.topic for c in reader.connections}
        held = {}
        for storage in getattr(reader.storage, 'storages', None) or []:
            for c in getattr(storage, 'connections', None) or []:
                if c.topic not in listed and c.msgcount:
                    held[c.topic] = held.get(c.topic, 0) + c.msgcount
        if held:
            unheld = sorted(t for t in listed if not any(
                c.topic == t for s in reader.storage.storages for c in s.connections))
            raise BagError(
                f'{os.path.join(self.path, "metadata.yaml")}: does not list '
                + ', '.join(f'{t} ({n} messages)' for t, n in sorted(held.items()))
                + ', which the storage files hold'
                + (f' (it lists {", ".join(unheld)}, which they do not)' if unheld else '')
                + '; move metadata.yaml aside and they are read by their own summary')

    def _storage_files(self, path):
        found = sorted(glob.glob(os.path.join(path, '*.mcap')), key=_natural)
        found += sorted(glob.glob(os.path.join(path, '*.db3')), key=_natural)
        zst = sorted(glob.glob(os.path.join(path, '*.mcap.zstd')), key=_natural)
        if not found and not zst:
            other = sorted(os.listdir(path))
            raise BagError(f'{path}: no metadata.yaml and no .mcap / .db3 file; not a bag '
                           f'directory' + (f' (it holds {", ".join(other[:5])})' if other
                                           else ' (it is empty)'))
        self.source = 'mcap summary (no metadata.yaml)'
        self.files = [os.path.basename(f) for f in found + zst]
        return found + [self._decompressed(z) for z in zst]

    def _single_file(self, path):
        self.files = [os.path.basename(path)]
        if path.endswith('.mcap') or path.endswith('.db3'):
            self.source = 'mcap summary' if path.endswith('.mcap') else 'sqlite3'
            return path
        if path.endswith('.mcap.zstd') or path.endswith('.db3.zstd'):
            self.compression = 'zstd (file)'
            self.source = 'zstd-compressed file'
            return self._decompressed(path)
        try:
            with open(path, 'rb') as fh:
                head = fh.read(len(ROS1_MAGIC))
        except OSError:
            head = b''
        if head == ROS1_MAGIC:
            raise BagError(ros1_bag_error(path))
        kind = _storage_magic(path)
        if kind:
            # told by its content; the storage readers here (rosbags) go by the name
            raise BagError(f'{path}: an {kind[0]} file, but not named {kind[1]} (a bare '
                           f'storage file is read by its ending); rename it to '
                           f'{os.path.splitext(path)[0]}{kind[1]}')
        raise BagError(f'{path}: not a bag (expected a bag directory, a .mcap or .db3 file, or '
                       f'its .zstd)')

    def _decompressed(self, path):
        """A file-compressed storage file, decompressed into a private temporary directory."""
        from backports import zstd
        if self._tmp is None:
            self._tmp = tempfile.mkdtemp(prefix='dmf_bag_')
            self._stack.callback(shutil.rmtree, self._tmp, True)
        out = os.path.join(self._tmp, os.path.basename(path)[:-len('.zstd')])
        try:
            with open(path, 'rb') as raw, zstd.open(raw, 'rb') as src, open(out, 'wb') as dst:
                shutil.copyfileobj(src, dst, 1 << 20)
        except (OSError, zstd.ZstdError) as err:
            raise BagError(f'{path}: not a valid zstd file ({err})') from None
        self.compression = 'zstd (file)'
        return out

    def _collect(self):
        from rosbags.interfaces import MessageDefinitionFormat
        self.topic_info = {}
        self._conns = []                  # (reader, connection, Topic)
        starts, ends, count, size = [], [], 0, 0
        for r in self._readers:
            storage = r.storage
            if hasattr(storage, 'storages'):                 # a directory with metadata.yaml
                self.storage_id = _storage_id(storage)
            else:
                self.storage_id = 'sqlite3' if str(r.path).endswith('.db3') else 'mcap'
            if r.message_count:
                starts.append(r.start_time)
                ends.append(r.end_time - 1)
            count += r.message_count
            for c in r.connections:
                name = normalise_type(c.msgtype)
                ext = c.ext
                t = self.topic_info.get(c.topic)
                if t is None:
                    enc = {MessageDefinitionFormat.MSG: 'ros2msg',
                           MessageDefinitionFormat.IDL: 'ros2idl'}.get(c.msgdef.format, '')
                    try:
                        qos = qos_dicts(getattr(ext, 'offered_qos_profiles', ()))
                    except (TypeError, ValueError, AttributeError, OverflowError) as err:
                        # a hand-edited metadata.yaml ('depth: {}', a duration in words)
                        # was a traceback of int()
                        self.close()
                        raise BagError(f'{self.path}: the offered QoS profiles of {c.topic} '
                                       f'(in {self.source}) are not rosbag2 QoS ({err}); '
                                       f'"dmf-cpva bag repair {self.path}" writes the bag '
                                       f'anew') from None
                    t = Topic(c.topic, name, getattr(ext, 'serialization_format', 'cdr'),
                              qos=qos,
                              type_hash=c.digest or '', schema_encoding=enc,
                              schema=c.msgdef.data if enc else '')
                    self.topic_info[c.topic] = t
                t.count += int(c.msgcount or 0)
                self._conns.append((r, c, t))
        # A topic in another serialization (json, protobuf: MCAP files of other tools, or a
        # repaired mixed bag) is set aside: the bag's ROS topics read as ever, and asking
        # for that one names why it cannot be read here.
        self.unreadable = {t.name: f'serialization format {t.serialization_format!r}; only '
                                   f'cdr is supported'
                           for t in self.topic_info.values() if t.serialization_format != 'cdr'}
        self.other_topics = {name: self.topic_info.pop(name) for name in self.unreadable}
        self._conns = [rct for rct in self._conns if rct[2].name not in self.unreadable]
        for f in self.files:
            try:
                size += os.path.getsize(os.path.join(os.path.dirname(self.path), f)
                                        if not os.path.isdir(self.path) else
                                        os.path.join(self.path, f))
            except OSError:
                pass
        if os.path.isfile(os.path.join(self.path, 'metadata.yaml')):
            size += os.path.getsize(os.path.join(self.path, 'metadata.yaml'))
        self.bag_size = size
        self.message_count = count
        self.start_ns = min(starts) if starts else 0
        self.end_ns = max(ends) if ends else 0
        self.duration_ns = self.end_ns - self.start_ns
        distro = [getattr(r.storage, 'metadata', None) for r in self._readers]
        self.ros_distro = next((m.ros_distro for m in distro if getattr(m, 'ros_distro', None)),
                               '') or _mcap_ros_distro(self._readers)
        self.topics = {n: t.type for n, t in self.topic_info.items()}
        self.info = self._metadata_yaml()
        self.custom_data = dict(self.info.get('custom_data') or {})

    def _metadata_yaml(self):
        return metadata_info(self.path)

    # -- use ------------------------------------------------------------------------------------
    def contract_topic(self, name):
        """The bag's name of the contract's topic ``name``: ``name`` itself, else the one
        topic recorded in a namespace (``/car1/dmf/speeds``: a recorder run with
        ``-r __ns:=/car1``), else None; a BagError when several namespaces hold it."""
        if name in self.topics:
            return name
        inside = sorted(t for t in self.topics if t.endswith(name))
        if len(inside) > 1:
            raise BagError(f'{self.path}: {len(inside)} namespaced {name} topics '
                           f'({", ".join(inside)}): one car at a time, naming its topic: '
                           f'dmf-cpva track (replay, view) {self.path} --topic NAME')
        return inside[0] if inside else None

    def check_topics(self, names, doing=''):
        """A BagError unless every topic of ``names`` is in the bag and readable here: one in
        another serialization is named with it, missing ones with the bag's topics.
        ``doing``: ' to replay' and the like, for the message."""
        other = sorted(set(names) & set(self.unreadable))
        if other:
            raise BagError(f'{self.path}: topic {other[0]} uses {self.unreadable[other[0]]}')
        missing = sorted(set(names) - set(self.topic_info))
        if missing:
            aside = ''.join(f'; set aside: {t} ({why})' for t, why in
                            sorted(self.unreadable.items()))
            raise BagError(f'{self.path}: no topic {", ".join(missing)}{doing}; the bag has '
                           f'{", ".join(sorted(self.topic_info)) or "no topics"}'
                           + (' in cdr' + aside if aside else ''))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self):
        stack, self._stack = getattr(self, '_stack', None), ExitStack()
        if stack is not None:
            stack.close()

    def messages(self, topics=None, start_ns=None):
        """Yield (topic, type, raw CDR bytes, log_time ns, None) in log-time order, streamed;
        ``topics`` an iterable of names (None: all), ``start_ns`` the first log time wanted.
        (The publish time is not available through this reader: None.)"""
        from rosbags.rosbag2.errors import ReaderError
        wanted = set(topics) if topics else None
        if wanted:
            self.check_topics(wanted)
        def stream(r, conns):
            sel = [c for rr, c, _ in self._conns if id(c) in conns]
            for conn, log_ns, raw in r.messages(sel, start=start_ns):
                t = conns[id(conn)] if id(conn) in conns else self.topic_info[conn.topic]
                yield t.name, t.type, raw, log_ns, None

        streams = []
        for r in self._readers:
            conns = {id(c): t for rr, c, t in self._conns
                     if rr is r and (wanted is None or c.topic in wanted)}
            if conns:
                streams.append(stream(r, conns))
        if not streams:
            return
        try:
            # Several storage files without metadata.yaml (split parts, or files recorded side
            # by side): merged on log time; equal times keep the files' order.
            yield from streams[0] if len(streams) == 1 else \
                heapq.merge(*streams, key=lambda m: m[3])
        except (ReaderError, OSError, ValueError, EOFError, KeyError, OverflowError,
                MemoryError, *_decompression_errors()) as err:
            # the records streamed here are chunks of at most chunk_size bytes
            text = 'a record longer than the memory' if isinstance(err, MemoryError) else \
                str(err) or type(err).__name__
            if 'not in timestamp order' in text:
                raise BagError(f'{self.path}: an MCAP file without message indexes whose '
                               f'messages are not in log-time order (valid, but this reader '
                               f'streams such a file only in order); "dmf-cpva bag repair '
                               f'{self.path}" writes it sorted and indexed') from None
            raise BagError(f'{self.path}: damaged MCAP file ({text}); '
                           f'salvage the intact messages with "dmf-cpva bag repair '
                           f'{self.path}"') from None


def first_value(raw):
    """The first element of a Float64MultiArray's data (row 0 = ``t_s`` of the contract's
    topics: a batch's first sample time, an estimate's time); +inf when it has none or is not
    one (sorted last)."""
    from .cdr import decode_f64_array
    try:
        data, _ = decode_f64_array(raw)
    except BagError:
        return float('inf')
    return float(data[0]) if data.size and np.isfinite(data[0]) else float('inf')


def ties_in_sample_order(messages, topics):
    """``messages`` (:meth:`BagReader.messages`) with the messages of each of ``topics``
    (Float64MultiArray topics whose data start with a time, as the contract's) that share one
    log time put in the order of their first values, in the places those messages had.
    Equal log times have no order in rosbag2: a recorder whose clock was a batch ahead logs
    two batches at one time (the shipped bags hold 5 - 17 such pairs) and a tool that rewrote
    the bag may store them the other way round; ``track`` reads such a bag in sample order,
    but replayed in file order the tracker dropped both batches of each pair as reordered
    (1700 samples, 98 estimates flagged of a run-up).  Only ties are decoded."""
    topics = set(topics)
    group = []

    def flush():
        for name in topics:
            idx = [i for i, m in enumerate(group) if m[0] == name]
            if len(idx) > 1:
                ordered = sorted((group[i] for i in idx), key=lambda m: first_value(m[2]))
                for i, m in zip(idx, ordered):
                    group[i] = m
        yield from group
        group.clear()

    for m in messages:
        if group and m[3] != group[0][3]:
            yield from flush()
        group.append(m)
    yield from flush()


def _complete_mcap_index(storage):
    """What rosbags (0.11) takes from an MCAP summary that a valid writer may leave out.

    The MCAP writers' options (python ``mcap``: ``repeat_schemas`` / ``repeat_channels`` /
    ``use_statistics`` off, ``index_types`` without message indexes; rosbag2's mcap storage
    config ``noRepeatedSchemas``, ``noRepeatedChannels``, ``noStatistics``,
    ``noMessageIndex``) give a summary with chunk indexes but without the schema and channel
    records, or chunks without message indexes.  rosbags then finds no topics at all (the
    channels are only in the chunks), or skips every chunk that has no message index (it picks
    a chunk by its indexed channels): 0 messages of a topic it counted.  Such a file is scanned
    once, as one without a summary is, and its chunks without an index are read whole."""
    from rosbags.rosbag2.storage_mcap import McapReader
    if not isinstance(storage, McapReader) or not storage.chunks:
        return
    unindexed = [c for c in storage.chunks if not c.message_index_offsets]
    if storage.connections and not unindexed:
        return
    storage.meta_scan()                     # schemas, channels and counts from the records
    stats = storage.statistics
    storage.connections[:] = [c._replace(msgcount=stats.channel_message_counts.get(c.id, 0))
                              for c in storage.connections]
    n = stats.message_count
    storage.metadata = storage.metadata._replace(
        duration=stats.end_time - stats.start_time + 1 if n else 0,
        start_time=stats.start_time if n else 2**63 - 1,
        end_time=stats.end_time + 1 if n else 0, message_count=n)
    for chunk in unindexed:                 # any channel may be in it: decompress and filter
        chunk.channel_count.update({cid: 1 for cid in storage.channels})


def _decompression_errors():
    """What a damaged compressed chunk raises: the zstd libraries' own errors (rosbags reads
    with backports.zstd, the mcap library with zstandard), lz4's RuntimeError."""
    import importlib
    errors = [RuntimeError]
    for module in ('backports.zstd', 'zstandard'):
        try:
            errors.append(importlib.import_module(module).ZstdError)
        except (ImportError, AttributeError):
            pass
    return tuple(errors)


def _natural(path):
    """Sort key: bag_2.mcap before bag_10.mcap (rosbag2 numbers split files _0, _1, ...)."""
    return [int(p) if p.isdigit() else p for p in re.split(r'(\d+)', os.path.basename(path))]


def _storage_magic(path):
    """('MCAP', '.mcap') or ('SQLite', '.db3') when the file starts as one, else None."""
    try:
        with open(path, 'rb') as fh:
            head = fh.read(16)
    except OSError:
        return None
    if head.startswith(b'\x89MCAP'):
        return 'MCAP', '.mcap'
    if head.startswith(b'SQLite format 3\x00'):
        return 'SQLite', '.db3'
    return None


def _mcap_ros_distro(readers):
    """ros_distro of the last ``rosbag2`` metadata record of an indexed MCAP file ('' if none)."""
    from mcap.reader import make_reader
    import yaml
    for r in readers:
        path = str(getattr(r, 'path', ''))
        if not path.endswith('.mcap') or not os.path.isfile(path):
            continue
        try:
            with open(path, 'rb') as fh:
                reader = make_reader(fh)
                summary = reader.get_summary()
                if summary is None or not summary.metadata_indexes:
                    continue
                found = ''
                for rec in reader.iter_metadata():
                    if rec.name == 'rosbag2':
                        # Jazzy: serialized_metadata; Humble / Iron wrote a ROS_DISTRO key
                        doc = yaml.safe_load(rec.metadata.get('serialized_metadata', ''))
                        doc = doc if isinstance(doc, dict) else {}
                        found = doc.get('ros_distro') or rec.metadata.get('ROS_DISTRO') or \
                            found
                return str(found)
        except Exception:  # noqa: BLE001 - informative only; the bag reads without it
            continue
    return ''


def metadata_info(bag_dir):
    """The bag's metadata.yaml (rosbag2_bagfile_information) as a dict, {} without one or
    where it does not parse (UnicodeDecodeError of a binary file is the caller's)."""
    import yaml
    path = os.path.join(bag_dir, 'metadata.yaml')
    if not os.path.isfile(path):
        return {}
    try:
        with open(path, encoding='utf-8') as fh:
            return (yaml.safe_load(fh) or {}).get('rosbag2_bagfile_information') or {}
    except (OSError, yaml.YAMLError, AttributeError):
        return {}


def _storage_id(dir_reader):
    plugins = {type(s).__name__ for s in dir_reader.storages}
    return 'sqlite3' if plugins == {'Sqlite3Reader'} else 'mcap'


def open_bag_check(path, topic=None, namespaced=False):
    """Open and close a bag: the one-line BagError of the reader for anything that is not a
    readable bag, before a command starts processes on it; with ``topic``, a bag without that
    Float64MultiArray topic too (``replay`` started the player and the tracker, then ended with
    the player's error and a log line).  ``namespaced``: the topic may be recorded in one
    namespace (``/car1/dmf/speeds``, a recorder run with ``-r __ns:=/car1``).  Returns the
    topic's name in the bag."""
    with BagReader(path) as bag:
        if namespaced and topic is not None:
            topic = bag.contract_topic(topic) or topic
        if topic is not None:
            bag.check_topics([topic], ' to replay')
        if topic is not None:
            _require_float_array(bag, path, topic)
        # a topic recorded without messages: the player and the tracker were started, and
        # the replay ended with 'order_tracker received no speeds on /dmf/speeds (see LOG)'
        if topic is not None and next(iter(bag.messages([topic])), None) is None:
            raise BagError(f'{path}: topic {topic} has no messages')
    return topic


def _require_float_array(bag, path, topic):
    """A BagError unless ``topic`` of the open ``bag`` carries the contract's stream type."""
    if bag.topics[topic] != FLOAT_ARRAY:
        raise BagError(f'{path}: {topic} is {bag.topics[topic]}, expected {FLOAT_ARRAY}')


def read_rows(path, topic, rows=None):
    """All messages of a Float64MultiArray topic as (log_ns array, [rows arrays], labels).
    Every message must have the same number of rows (``rows`` if given; by default the rows of
    /dmf/speeds for that topic): a BagError names the first message that has not."""
    from .. import topics as tp
    if rows is None and topic == tp.SPEEDS:
        rows = len(tp.SPEED_ROWS)
    times, batches, labels = [], [], ()
    with BagReader(path) as bag:
        bag.check_topics([topic])
        _require_float_array(bag, path, topic)
        for k, (_, _, raw, log_ns, _) in enumerate(bag.messages([topic])):
            try:
                r, labels = decode_rows(raw)
            except BagError as err:
                raise BagError(f'{path}: {topic} message {k}: {err}') from None
            want = batches[0].shape[0] if batches else rows
            flat = not labels and r.shape[0] == 1
            # a flat array where rows are expected, rows that change from one message to the
            # next, or a layout with its two dimensions swapped (samples x rows); a topic of
            # other rows throughout is named by unpack_speeds
            swapped = rows is not None and r.ndim == 2 and r.shape[1] == want
            if want is not None and r.shape[0] != want and (flat or batches or swapped):
                what = (f'an empty layout.dim (a flat array of {r.size} values)' if flat
                        else f'{r.shape[0]} rows' + (
                            f' (layout.dim {" x ".join(map(str, labels))})' if labels else ''))
                raise BagError(f'{path}: {topic} message {k} has {what}; expected {want} rows '
                               f'x N samples in layout.dim' + (
                                   f' ({", ".join(tp.SPEED_ROWS)})'
                                   if want == len(tp.SPEED_ROWS) else ''))
            times.append(log_ns)
            batches.append(r)
    return np.array(times, dtype=np.int64), batches, labels


NEW_RUN_BACK = 0.5      # [s] samples starting again by more: a new run (as the tracker's)


def check_sample_order(path, topic, log_ns, batches, notes=None):
    """Batches of a speed topic (row 0 t_s) in log-time order must follow each other in
    sample time too.  Where they do not, but every batch is distinct and, in the order of
    their sample times, each starts after the one before it ends (the log times are off, not
    the samples: a /clock that went back or stalled while a recorder with use_sim_time ran),
    they are returned in sample order, with a line in ``notes``.  Otherwise a BagError names
    the first message whose samples do not start after the last sample of the one before it
    (a batch duplicated or overlapping), where the samples' own check would only say
    'non-monotonic time stamp at sample N'."""
    last, last_k = None, None
    for k, (ns, rows) in enumerate(zip(log_ns, batches)):
        t = rows[0][np.isfinite(rows[0])] if rows.shape[1] else rows[0]
        if not t.size:
            continue
        if last is not None and t[0] < last - NEW_RUN_BACK and ns >= log_ns[last_k]:
            # the log times go on and the samples start again: a new run of the source (a
            # simulator started again into one recording, docs/bags.md)
            runs = 1 + sum(1 for a, b in zip(batches, batches[1:])
                           if a.shape[1] and b.shape[1] and b[0][0] < a[0][-1] - NEW_RUN_BACK)
            raise BagError(f'{path}: {topic} holds {runs} runs of its source: at message {k} '
                           f'(log time {int(ns) / 1e9:.9f} s) its samples start again, from '
                           f't = {t[0]:.6f} s after t = {last:.6f} s; track tracks one run: '
                           f'dmf-cpva replay tracks each (the tracker starts afresh at each '
                           f'run), or record one run per bag')
        if last is not None and t[0] <= last:
            same = next((j for j in range(k) if rows.shape == batches[j].shape and
                         np.array_equal(rows, batches[j], equal_nan=True)), None)
            if same is None:
                ordered = _in_sample_order(batches)
                if ordered is not None:
                    if notes is not None:
                        notes.append(
                            f'note: {topic}: its log times do not follow its samples (message '
                            f'{k}, log time {int(ns) / 1e9:.9f} s, holds samples from t = '
                            f'{t[0]:.6f} s, before the last of message {last_k}, t = '
                            f'{last:.6f} s; a /clock that went back while it was recorded?): '
                            f'read in the order of the samples, which follow each other')
                    return ordered
            what = (f'a copy of message {same}' if same is not None else
                    f'samples from t = {t[0]:.6f} s, not after the last of message {last_k} '
                    f'(t = {last:.6f} s)')
            raise BagError(f'{path}: {topic} message {k} (log time {int(ns) / 1e9:.9f} s) '
                           f'holds {what}: its batches in log-time order do not follow each '
                           f'other in sample time (a batch duplicated or reordered where it '
                           f'was recorded)')
        last, last_k = t[-1], k
    return batches


def _in_sample_order(batches):
    """The batches sorted by their first sample time when, so sorted, each starts after the
    one before it ends; None when they overlap (or one has no finite time)."""
    firsts, lasts = [], []
    for rows in batches:
        t = rows[0][np.isfinite(rows[0])] if rows.shape[1] else rows[0]
        if not t.size:
            return None
        firsts.append(t[0])
        lasts.append(t[-1])
    order = np.argsort(np.asarray(firsts), kind='stable')
    f, la = np.asarray(firsts)[order], np.asarray(lasts)[order]
    if np.any(f[1:] <= la[:-1]):
        return None
    return [batches[i] for i in order]


def read_speed_topic(path, topic, channel=0, notes=None):
    """Samples of a speed-batch topic (rows t_s, omega..., flags...; see README) as
    (t [s], omega [rad/s], flags) of channel ``channel``; ``notes`` collects what the user
    should know of the reading (:func:`check_sample_order`)."""
    from ..topics import SPEED_ROWS, unpack_speeds
    log_ns, batches, _ = read_rows(path, topic, rows=len(SPEED_ROWS))
    if not batches:
        raise BagError(f'{path}: topic {topic} has no messages')
    batches = check_sample_order(path, topic, log_ns, batches, notes)
    t, omega, flags = unpack_speeds(np.concatenate(batches, axis=1), topic)
    if not 0 <= channel < omega.shape[0]:
        raise BagError(f'{topic}: channel {channel}; the topic carries {omega.shape[0]}')
    return t, omega[channel], flags[channel]
