"""rosbag2 (Jazzy) bag writer: ``NAME/metadata.yaml`` (version 9) + ``NAME/NAME_0.mcap``.

MCAP profile ``ros2``, one ``ros2msg`` schema per type, ``cdr`` channels carrying
``offered_qos_profiles`` and ``topic_type_hash`` metadata, messages stored as the raw wire
bytes given (``sequence`` 0, ``log_time`` = receive time, ``publish_time`` = send time, ns),
``rosbag2`` metadata records at open and close, chunked with message / chunk / metadata
indexes.  The file is flushed after every completed chunk, so a recorder killed with SIGKILL
loses at most the chunk being filled; ``dmf-cpva bag repair`` rebuilds the rest.
"""
import contextlib
import json
import os

from mcap.writer import CompressionType, Writer
import yaml

from ..errors import BagError
from .msgdefs import definition, type_hash

INF_SEC = 9223372036
INF_NSEC = 854775807
DEFAULT_QOS = [{
    'history': 'unknown', 'depth': 0, 'reliability': 'reliable', 'durability': 'volatile',
    'deadline': {'sec': INF_SEC, 'nsec': INF_NSEC},
    'lifespan': {'sec': INF_SEC, 'nsec': INF_NSEC},
    'liveliness': 'automatic',
    'liveliness_lease_duration': {'sec': INF_SEC, 'nsec': INF_NSEC},
    'avoid_ros_namespace_conventions': False,
}]
COMPRESSION = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
               'lz4': CompressionType.LZ4}
LIBRARY = 'dmf_cpva_ros bag writer (mcap-python)'
TOPICS_RECORD = 'dmf_cpva_ros.topic'


def _failed(error, oserror):
    """``error`` carrying the OSError it reports as ``oserror``: a
    caller that wrote the bag under a temporary name (:func:`..outputs.staged_dir`) says it
    in its own words, naming the bag the user asked for."""
    error.oserror = oserror
    return error


class _PlainDumper(yaml.SafeDumper):
    """YAML without anchors and aliases: topics sharing one QoS list are written out each in
    full, as rosbag2 writes metadata.yaml (a strict reader of it need not know aliases)."""

    def ignore_aliases(self, data):
        return True


def _dump(doc):
    return yaml.dump(doc, Dumper=_PlainDumper, default_flow_style=False, sort_keys=False)


def qos_yaml(profiles):
    """The v9 channel-metadata string: a YAML sequence with string policies."""
    return _dump(profiles).rstrip('\n')


class BagWriter:
    """Write a rosbag2 bag directory.  ``__init__`` only validates; use as a context manager
    or call :meth:`open` / :meth:`close`.

    >>> with BagWriter('out/run1') as bag:
    ...     bag.add_topic('/dmf/speeds', 'std_msgs/msg/Float64MultiArray')
    ...     bag.write('/dmf/speeds', raw_cdr, recv_ns)
    """

    def __init__(self, path, chunk_size=768 * 1024, compression='none', overwrite=False,
                 custom_data=None):
        self.path = os.path.abspath(str(path))
        self.name = os.path.basename(self.path.rstrip('/'))
        if not self.name:
            raise BagError(f'{path}: not a usable bag directory name')
        if os.path.exists(self.path) and not overwrite:
            raise BagError(f'{self.path} exists already, not overwriting')
        if compression not in COMPRESSION:
            raise BagError(f'compression {compression!r}: expected one of {sorted(COMPRESSION)}')
        if chunk_size < 1024:
            raise BagError(f'chunk_size {chunk_size}: expected at least 1024 bytes')
        self.chunk_size = int(chunk_size)
        self.compression = compression
        self.custom_data = dict(custom_data or {})
        self.file_name = f'{self.name}_0.mcap'
        self._fh = None
        self._writer = None
        self._schemas = {}
        self._schema_copy = {}
        self._topics = {}           # name -> dict(type, qos, hash, channel_id, count)
        self._start = None
        self._end = None
        self.message_count = 0
        self.closed = False
        self.failed = None          # the OSError that ended the writing (a full disk)
        self._good = 0              # the file's length up to its last completed flush
        self._kept = (0, {}, None, None)   # count, per topic, first and last log time of the
        #                                    messages in completed, flushed chunks
        self.empty_definitions = []   # types whose definition was not found (left empty)

    # -- lifecycle ----------------------------------------------------------------------------
    def open(self):
        created = not os.path.exists(self.path)
        try:
            os.makedirs(self.path, exist_ok=True)
            self._fh = open(os.path.join(self.path, self.file_name), 'wb')
            self._writer = Writer(self._fh, chunk_size=self.chunk_size,
                                  compression=COMPRESSION[self.compression])
            self._writer.start(profile='ros2', library=LIBRARY)
            self._writer.add_metadata('rosbag2', {'serialized_metadata': self._metadata_yaml(
                inner=True, opening=True)})
            self._flush()
        except OSError as err:          # a full disk already: no bag, not a traceback
            if self._fh is not None:
                with contextlib.suppress(OSError):
                    self._fh.close()
                self._fh = self._writer = None
                # nothing of a bag was written: no empty file left looking like one
                with contextlib.suppress(OSError):
                    os.remove(os.path.join(self.path, self.file_name))
                    if created:
                        os.rmdir(self.path)
            raise _failed(BagError(f'{self.path}: cannot create the bag: {err.strerror}'),
                          err) from None
        return self

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    def add_topic(self, topic, type_name, qos_profiles=None, type_description_hash=None,
                  schema=None, missing_definition='error', message_encoding='cdr',
                  schemaless=False):
        """Register a topic.  The schema text and hash come from the installed definitions,
        unless ``schema`` = (encoding, data bytes) gives the record to store as it is (``bag
        repair`` keeps the schema records of the file it salvages).  A type without a
        definition here is a BagError (a misspelt type written by a program), or with
        ``missing_definition='empty'`` (a recorder taking what the graph carries) stored
        with an empty one, as rosbag2 does, and listed in ``empty_definitions``.
        ``message_encoding`` (the channel's, and metadata.yaml's serialization_format) and
        ``schemaless`` (a channel with schema id 0, as MCAP allows for self-describing
        encodings such as json) are for ``bag repair``, which keeps what it salvages as it
        was written."""
        if self._writer is None:
            raise BagError('bag is not open')
        if topic in self._topics:
            return
        if schemaless:
            pass
        elif type_name not in self._schemas:
            if schema is not None:
                encoding, data = schema
            else:
                try:
                    encoding, data = 'ros2msg', definition(type_name).encode('utf-8')
                except BagError:
                    if missing_definition != 'empty':
                        raise
                    # no .msg for it here (an action's or a service event's type, a package
                    # without its definitions): rosbag2 leaves such a definition empty
                    # (encoding '', no text) and records the topic; so does this writer
                    encoding, data = '', b''
                    self.empty_definitions.append(type_name)
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding=encoding, data=bytes(data))
            self._schema_copy[type_name] = (encoding, bytes(data))
        qos = qos_profiles or DEFAULT_QOS
        if type_description_hash is None and schemaless:
            thash = ''
        elif type_description_hash is None:
            try:
                thash = type_hash(type_name)
            except BagError:
                thash = ''
        else:
            thash = type_description_hash
        cid = self._writer.register_channel(
            topic=topic, message_encoding=message_encoding,
            schema_id=0 if schemaless else self._schemas[type_name],
            metadata={'offered_qos_profiles': qos_yaml(qos), 'topic_type_hash': thash})
        self._topics[topic] = {'type': type_name, 'qos': qos, 'hash': thash, 'channel': cid,
                               'count': 0, 'encoding': message_encoding}
        # The channel record sits inside the chunk being filled; a copy outside the chunks lets
        # ``bag repair`` recover the topic even if that chunk is lost.
        copy = {'channel_id': cid, 'type': type_name, 'qos': qos, 'hash': thash}
        if message_encoding != 'cdr':
            copy['encoding'] = message_encoding
        if schemaless:
            copy['schemaless'] = True
        else:
            sch = self._schema_copy[type_name]
            copy.update(schema_encoding=sch[0], schema=bytes(sch[1]).decode('utf-8', 'replace'))
        if self.failed is not None:     # nothing more goes into the file (see write)
            return
        try:
            self._writer.add_metadata(TOPICS_RECORD, {topic: json.dumps(copy)})
            self._flush()
        except OSError as err:          # the disk filled while a topic was added
            self.failed = err
            raise _failed(BagError(f'{self.path}: writing failed ({err.strerror}); the bag '
                                   f'holds every chunk before this one ({self._kept[0]} '
                                   f'messages)'), err) from None

    def update_qos(self, topic, qos_profiles):
        """The offered profiles of a topic as finally seen (publishers that joined later);
        they go into metadata.yaml at close."""
        if topic in self._topics and qos_profiles:
            self._topics[topic]['qos'] = list(qos_profiles)

    def write(self, topic, data, recv_ns, send_ns=None):
        """Store one serialized (CDR) message; times in integer nanoseconds."""
        info = self._topics.get(topic)
        if info is None:
            raise BagError(f'topic {topic!r} was not added to the bag')
        if self.failed is not None:
            raise BagError(f'{self.path}: writing failed before ({self.failed.strerror}); '
                           f'nothing more is written')
        recv_ns = int(recv_ns)
        send_ns = recv_ns if send_ns is None else int(send_ns)
        # MCAP stores both times as unsigned 64-bit nanoseconds: one outside that, let through,
        # stopped the MCAP library half-way through the record, and the file could then not
        # be finished either (no summary, no metadata.yaml: "argument out of range")
        for what, ns in (('log time', recv_ns), ('publish time', send_ns)):
            if not 0 <= ns < 1 << 64:
                raise BagError(f'{self.path}: {topic}: {what} {ns} ns is outside what a bag '
                               f'stores (0 to 2^64 - 1 ns); the message is not written')
        before = self._fh.tell()
        try:
            self._writer.add_message(info['channel'], log_time=recv_ns, data=bytes(data),
                                     publish_time=send_ns, sequence=0)
            completed = self._fh.tell() != before
            if completed:                           # a chunk was completed: make it durable
                self._flush()
        except OSError as err:
            self.failed = err
            raise _failed(BagError(f'{self.path}: writing failed ({err.strerror}); the bag '
                                   f'holds every chunk before this one ({self._kept[0]} '
                                   f'messages)'), err) from None
        info['count'] += 1
        self.message_count += 1
        self._start = recv_ns if self._start is None else min(self._start, recv_ns)
        self._end = recv_ns if self._end is None else max(self._end, recv_ns)
        if completed:               # this message is in the chunk just written (mcap-python)
            self._kept = (self.message_count, {t: i['count'] for t, i in self._topics.items()},
                          self._start, self._end)

    @property
    def kept_counts(self):
        """(messages, {topic: messages}) the bag holds: every one written, or after a write
        failure those of its completed chunks."""
        if self.failed is None:
            return self.message_count, {t: i['count'] for t, i in self._topics.items()}
        return self._kept[0], {t: self._kept[1].get(t, 0) for t in self._topics}

    def _flush(self):
        self._fh.flush()
        self._good = self._fh.tell()

    def close(self):
        """Finish the MCAP (summary, indexes) and write metadata.yaml.  Idempotent."""
        if self.closed or self._writer is None:
            return
        self.closed = True
        if self.failed is None:
            try:
                self._writer.add_metadata('rosbag2', {'serialized_metadata':
                                                      self._metadata_yaml(inner=True)})
                self._writer.finish()
                self._fh.flush()
                os.fsync(self._fh.fileno())
            except OSError as err:
                self.failed = err
        try:
            self._fh.close()        # after a failure its buffer cannot be written either
        except OSError as err:
            self.failed = self.failed or err
        if self.failed is None:
            meta = os.path.join(self.path, 'metadata.yaml')
            try:
                with open(meta, 'w', encoding='utf-8') as fh:
                    fh.write(self._metadata_yaml())
            except OSError as err:      # the MCAP file is complete and reads without it
                with contextlib.suppress(OSError):
                    os.remove(meta)     # an empty or cut one was refused by every reader
                raise _failed(BagError(f'{self.path}: metadata.yaml could not be written '
                                       f'({err.strerror}); {self.file_name} is complete, all '
                                       f'{self.message_count} messages'), err) from None
            return
        # The MCAP file ends in the chunk that could not be written: it is cut back to its last
        # completed chunk (which frees the space the cut one took) and finished there with a
        # summary of what it holds, so that it reads as it is, here and in rosbags (it ended
        # without one, and both refused it until `bag repair`); metadata.yaml counts the same.
        count, per_topic, start, end = self._kept
        kept = {t: dict(i, count=per_topic.get(t, 0)) for t, i in self._topics.items()}
        finished = self._finish_kept(kept, count, start, end)
        meta = os.path.join(self.path, 'metadata.yaml')
        try:
            with open(meta, 'w', encoding='utf-8') as fh:
                fh.write(metadata_yaml(kept, start, end, count, self.file_name,
                                       self.custom_data))
            said = ''
        except OSError as err:
            # an empty or cut metadata.yaml was refused by every reader; none is read
            with contextlib.suppress(OSError):
                os.remove(meta)
            said = f'; metadata.yaml could not be written ({err.strerror})'
        how = ('readable as it is' if finished else
               f'"dmf-cpva bag repair {self.path}" makes them readable')
        raise _failed(BagError(f'{self.path}: writing failed ({self.failed.strerror}); the bag '
                               f'keeps the {count} of {self.message_count} messages in its '
                               f'completed chunks, {how}{said}'), self.failed)

    def _finish_kept(self, kept, count, start, end):
        """After a failed write: cut the MCAP file back to its last completed flush and end it
        there with the summary (schemas, channels, statistics and indexes of the chunks it
        holds) and footer the mcap writer keeps in memory, the chunk it could not write and
        the messages after it left out.  False if even that could not be written (then the
        file is cut back again, for ``bag repair``)."""
        file = os.path.join(self.path, self.file_name)
        w, good = self._writer, self._good
        try:
            os.truncate(file, good)
            with open(file, 'r+b') as fh:
                fh.seek(good)
                # the writer's state, by its private names (mcap 1.x): its stream, its cut
                # chunk dropped, its indexes and statistics those of what the file keeps
                w._Writer__stream = fh
                w._Writer__record_builder.end()
                if w._Writer__chunk_builder is not None:
                    w._Writer__chunk_builder.reset()
                chunks = [c for c in w._Writer__chunk_indices
                          if c.chunk_start_offset + c.chunk_length <= good]
                w._Writer__chunk_indices[:] = chunks
                w._Writer__metadata_indexes[:] = [m for m in w._Writer__metadata_indexes
                                                  if m.offset + m.length <= good]
                stats = w._Writer__statistics
                stats.message_count = count
                stats.chunk_count = len(chunks)
                stats.metadata_count = len(w._Writer__metadata_indexes)
                stats.channel_message_counts.clear()
                for info in kept.values():
                    if info['count']:
                        stats.channel_message_counts[info['channel']] = info['count']
                stats.message_start_time = start or 0
                stats.message_end_time = end or 0
                w.add_metadata('rosbag2', {'serialized_metadata': metadata_yaml(
                    kept, start, end, count, self.file_name, self.custom_data, inner=True)})
                w.finish()
                fh.flush()
                os.fsync(fh.fileno())
            return True
        except (OSError, AttributeError):
            with contextlib.suppress(OSError):
                os.truncate(file, good)
            return False

    # -- metadata -------------------------------------------------------------------------------
    def _metadata_yaml(self, inner=False, opening=False):
        return metadata_yaml(self._topics, self._start, self._end, self.message_count,
                             self.file_name, self.custom_data, inner=inner, opening=opening)


def metadata_yaml(topics, start, end, count, file_name, custom_data=None, inner=False,
                  opening=False):
    """BagMetadata version 9 as rosbag2 writes it (``inner``: without the top-level key, as in
    the MCAP ``rosbag2`` metadata record)."""
    start_ns = (9223372036854775807 if opening or start is None else int(start))
    duration = 0 if opening or start is None else int(end - start)
    count = 0 if opening else int(count)
    info = {
        'version': 9,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start_ns},
        'message_count': count,
        'topics_with_message_count': [{
            'topic_metadata': {
                'name': name,
                'type': t['type'],
                'serialization_format': t.get('encoding', 'cdr'),
                'offered_qos_profiles': t['qos'],
                'type_description_hash': t['hash'],
            },
            'message_count': 0 if opening else t['count'],
        } for name, t in topics.items()],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{
            'path': file_name,
            'starting_time': {'nanoseconds_since_epoch': start_ns},
            'duration': {'nanoseconds': duration},
            'message_count': count,
        }],
        # a mapping of strings even when empty: rosbag2 reads it as
        # node["custom_data"].as<std::unordered_map<std::string, std::string>>(), which throws
        # "bad conversion" on null (what an empty one was written as)
        'custom_data': {str(k): '' if v is None else str(v)
                        for k, v in (custom_data or {}).items()},
        'ros_distro': os.environ.get('ROS_DISTRO', 'jazzy'),
    }
    doc = info if inner else {'rosbag2_bagfile_information': info}
    return _dump(doc)
