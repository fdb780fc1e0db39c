"""Salvage a damaged or unfinished bag: every intact message into a new, valid bag.

Walks the MCAP file record by record without trusting its summary or metadata.yaml (both are
missing after a SIGKILL or a full disk): schemas and channels are collected, each chunk is
decompressed and CRC-checked, a damaged chunk is skipped (its messages counted as lost), and
a damaged record between chunks is skipped up to the next intact chunk (found by its CRC), and
the walk stops at a truncated tail.  The salvaged messages are
written with :class:`BagWriter`, which also writes metadata.yaml.

Two passes, bounded memory: the first walk keeps the records that describe the bag (schemas,
channels, metadata) and, per intact chunk (or run of unchunked messages), only where it is,
its first log time and its messages' place in the reading order; the second reads the units
again in order of their first log time and writes each message as soon as no unit still to
be read can hold an earlier one.  The output is the log-time order of the messages, ties in
reading order (files in their order, as the one-pass version that held every message in
memory sorted them), held in memory only where units overlap in time.  The schema records are the
file's own (never rebuilt from the definitions installed here, so types that are not installed
are salvaged too); a schema whose record was lost is taken from the copy the project's writer
keeps outside the chunks, else written empty (rosbag2's convention for an unknown definition).
The new bag is built in a temporary directory beside the output and renamed into place at the
end: a failure leaves no partial output behind.

    dmf-cpva bag repair BAG_DIR [--out NEW_DIR]
"""
from dataclasses import dataclass, field
import glob
import heapq
import io
import json
import os
import shutil
import struct
import tempfile

from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
import yaml

from ..errors import BagError
from .reader import _natural, metadata_info
from .writer import TOPICS_RECORD, BagWriter


@dataclass
class RepairReport:
    source: str
    output: str
    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    truncated: bool = False
    stop_reason: str = ''
    skipped: list = field(default_factory=list)        # (offset, bytes) of damaged stretches
    per_topic: dict = field(default_factory=dict)
    dropped: dict = field(default_factory=dict)        # topic -> (messages, why)
    custom_data: dict = field(default_factory=dict)   # kept from metadata.yaml or the file
    decompressed: int = 0                              # message-compressed payloads
    partial_chunk: int = 0            # messages taken from the chunk the file ends inside
    partial_compression: str = ''     # that chunk's compression ('' uncompressed)

    def summary(self):
        lines = [f'salvaged {self.messages} messages from {self.source} into {self.output}',
                 f'  chunks read {self.chunks}, damaged and skipped {self.bad_chunks}']
        for offset, size in self.skipped:
            lines.append(f'  {size} bytes of damaged records skipped at byte {offset}, up to '
                         f'the next intact chunk')
        if self.truncated:
            lines.append(f'  the file ends early: {self.stop_reason}')
        if self.partial_chunk:
            how = (f'{self.partial_compression}-compressed chunk the file ends inside '
                   f'(the whole records of what its cut stream decompresses to'
                   if self.partial_compression else
                   'uncompressed chunk the file ends inside (whole records')
            lines.append(f'  {self.partial_chunk} messages taken from the {how}; the '
                         f"chunk's CRC, over all of it, cannot be checked)")
        if self.decompressed:
            lines.append(f'  {self.decompressed} messages were zstd-compressed one by one '
                         f'(compression_mode message): written decompressed')
        if self.custom_data:
            lines.append('  custom_data kept: ' + ', '.join(
                f'{k}={v}' for k, v in sorted(self.custom_data.items())))
        for topic, n in sorted(self.per_topic.items()):
            lines.append(f'  {topic}: {n}')
        for topic, (n, why) in sorted(self.dropped.items()):
            lines.append(f'  not salvaged: {topic}, {n} message(s) ({why})')
        return '\n'.join(lines)


def find_mcap(path):
    if not os.path.exists(path):
        raise BagError(f'{path}: no such bag directory or .mcap file')
    if os.path.isfile(path) and path.endswith('.mcap'):
        return [path]
    files = sorted(glob.glob(os.path.join(path, '*.mcap')), key=_natural)
    if not files:
        other = sorted(glob.glob(os.path.join(path, '*.db3')) + glob.glob(
            os.path.join(path, '*.zstd'))) if os.path.isdir(path) else [path]
        if other:
            raise BagError(f'{path}: no .mcap file to repair ({os.path.basename(other[0])}: '
                           f'bag repair rebuilds MCAP files only, not sqlite3 or '
                           f'file-compressed ones)')
        raise BagError(f'{path}: no .mcap file to repair')
    return files


def _as_custom(data):
    """custom_data as str -> str, or None where it is missing or not a mapping."""
    if not isinstance(data, dict) or not data:
        return None
    return {str(k): str(v) for k, v in data.items()}


def _custom_data_text(text):
    """custom_data of the serialized_metadata of the MCAP's 'rosbag2' record (metadata.yaml's
    content, with or without its top key), or None where it is missing or unreadable."""
    try:
        info = yaml.safe_load(text) if text else None
        info = info.get('rosbag2_bagfile_information', info)
        return _as_custom(info.get('custom_data'))
    except (yaml.YAMLError, AttributeError):
        return None


def _custom_data_file(path):
    """custom_data of the bag directory's metadata.yaml, or None."""
    if not os.path.isdir(path):
        return None
    try:
        info = metadata_info(path)
    except UnicodeDecodeError:
        return None
    return _as_custom(info.get('custom_data') if isinstance(info, dict) else None)


UNIT_MESSAGES = 4096      # unchunked messages re-read as one unit (a chunk is one unit) ...
UNIT_BYTES = 4 << 20      # ... or as many as hold this much data


@dataclass
class _Unit:
    """A stretch of one file to read again: a chunk (``chunk``) or ``messages`` records from
    ``offset`` (a run of unchunked messages); ``first`` the smallest log time in it, ``seq`` the
    reading-order number of its first message (the next ones follow on)."""

    first: int
    seq: int
    fi: int
    offset: int
    chunk: bool
    messages: int = 0
    size: int = 0
    partial: bool = False     # the records of a chunk the file ends inside ...
    raw: bytes = b''          # ... (those records' bytes, decompressed)


CHUNK_OPCODE = 0x06
COMPRESSIONS = (b'', b'zstd', b'lz4')


def _intact_chunk_at(mm, i):
    """Whether a whole, intact chunk record starts at byte ``i`` of the mapped file ``mm``: its
    fields consistent with its length, its records decompressed and CRC-checked."""
    end = len(mm)
    if i + 9 + 36 > end or mm[i] != CHUNK_OPCODE:
        return False
    length = int.from_bytes(mm[i + 1:i + 9], 'little')
    body = i + 9
    if length < 36 or body + length > end:
        return False
    clen = int.from_bytes(mm[body + 28:body + 32], 'little')
    if clen > 8 or bytes(mm[body + 32:body + 32 + clen]) not in COMPRESSIONS:
        return False
    at = body + 32 + clen
    if at + 8 + int.from_bytes(mm[at:at + 8], 'little') != body + length:
        return False
    import io
    try:
        chunk = next(StreamReader(io.BytesIO(bytes(mm[i:body + length])), skip_magic=True,
                                  emit_chunks=True, record_size_limit=1 << 30).records)
        breakup_chunk(chunk, validate_crc=True)
    except Exception:  # noqa: BLE001 - any inconsistency: not a chunk
        return False
    return True


def _next_intact_chunk(fh, start):
    """The offset of the first intact chunk record at or after ``start``, or None."""
    import mmap
    try:
        mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    except (ValueError, OSError):                 # an empty file
        return None
    with mm:
        i = start
        while True:
            i = mm.find(bytes([CHUNK_OPCODE]), i)
            if i < 0:
                return None
            if _intact_chunk_at(mm, i):
                return i
            i += 1


def _partial_chunk(fh, start):
    """The complete records of a chunk that the file ends inside (a writer killed or out of
    disk while writing it; rosbag2 writes its chunks uncompressed by default, and its schemas
    and channels inside them): (its compression, [records], their bytes), or None when no
    chunk starts at ``start`` or it holds no whole record.  A compressed chunk (zstd, lz4)
    gives what the cut stream decompresses to.  A chunk's CRC covers the whole of it, so
    these records are checked only by their own framing (opcode, length)."""
    fh.seek(start)
    head = fh.read(1 + 8 + 8 + 8 + 8 + 4 + 4)
    if len(head) < 41 or head[0] != CHUNK_OPCODE:
        return None
    size = struct.unpack_from('<Q', head, 25)[0]           # its records, uncompressed
    n = struct.unpack_from('<I', head, 37)[0]
    comp = fh.read(n)
    if comp not in COMPRESSIONS:
        return None
    if len(fh.read(8)) < 8:                    # the records' length
        return None
    data = _decompressed_prefix(comp, fh.read(), size)
    pos = 0
    while pos + 9 <= len(data):
        length = struct.unpack_from('<Q', data, pos + 1)[0]
        if pos + 9 + length > len(data):
            break
        pos += 9 + length
    if not pos:
        return None
    records = _whole_records(bytes(data[:pos]))
    return (comp.decode(), records, bytes(data[:pos])) if records else None


def _whole_records(raw):
    """The records of ``raw`` (a cut chunk's whole records) up to the first it cannot read."""
    records = []
    try:
        for r in StreamReader(io.BytesIO(raw), skip_magic=True,
                              record_size_limit=1 << 30).records:
            records.append(r)
    except Exception:  # noqa: BLE001 - the end of the whole records (no footer), or garbage
        pass
    return records


def _decompressed_prefix(comp, data, size):
    """What the start of a compressed stream that was cut short decompresses to (at most
    ``size`` bytes, the chunk's uncompressed size); b'' where it cannot be read at all."""
    if not comp:
        return data[:size]
    try:
        if comp == b'zstd':
            import zstandard
            return zstandard.ZstdDecompressor().decompressobj().decompress(data)[:size]
        import lz4.frame
        return lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=size)
    except Exception:  # noqa: BLE001 - damaged from its start: nothing to take
        return b''


def _walk(files, report, take):
    """Pass 1: every record of every file to ``take(fi, record)`` (those inside intact chunks
    too), each message counted; returns the units that hold messages, in reading order.  A
    record that cannot be read (its bytes damaged, or a length that runs past the file) does
    not end the walk while an intact chunk follows: the walk goes on from the first one after
    the last chunk it read."""
    units, seq = [], 0
    for fi, f in enumerate(files):
        try:
            fh = open(f, 'rb')
        except OSError as err:
            raise BagError(f'{f}: cannot read: {err.strerror}') from None
        with fh:
            reader = StreamReader(fh, emit_chunks=True, record_size_limit=1 << 30)
            loose = None                          # the run of unchunked messages being read
            start = fh.tell()                     # where the next record begins
            # the end of the last chunk read (every chunk read lies before it: the walk only
            # goes forward), and where the walk was taken up again
            after_chunk, tried = 0, set()
            while reader is not None:
                try:
                    for rec in reader.records:
                        loose, seq = _take_record(fi, rec, start, loose, seq, units, report,
                                                  take)
                        start = fh.tell()
                        if isinstance(rec, Chunk):
                            after_chunk = start
                    reader = None
                except Exception as err:  # noqa: BLE001 - a damaged record or a truncated tail
                    nxt = _next_intact_chunk(fh, max(after_chunk, 1))
                    while nxt is not None and nxt in tried:
                        nxt = _next_intact_chunk(fh, nxt + 1)
                    part = _partial_chunk(fh, start) if nxt is None else None
                    if part is not None:
                        comp, records, raw = part
                        times = []
                        for r in records:
                            take(fi, r)
                            if isinstance(r, Message):
                                times.append(r.log_time)
                        if times:
                            units.append(_Unit(min(times), seq, fi, start, False,
                                               messages=len(times), partial=True, raw=raw))
                            seq += len(times)
                        report.partial_chunk = len(times)
                        report.partial_compression = comp
                    if nxt is None:
                        report.truncated = True
                        report.stop_reason = f'{type(err).__name__}: {err}' if str(err) else \
                            type(err).__name__
                        reader = None
                        continue
                    tried.add(nxt)
                    report.skipped.append((start, max(nxt - start, 0)))
                    fh.seek(nxt)
                    start = nxt
                    loose = None
                    reader = StreamReader(fh, skip_magic=True, emit_chunks=True,
                                          record_size_limit=1 << 30)
    return units


def _take_record(fi, rec, start, loose, seq, units, report, take):
    """One record of pass 1 (``start``: its offset); -> (the run of unchunked messages being
    read, the next message's reading-order number)."""
    if isinstance(rec, Chunk):
        loose = None
        report.chunks += 1
        try:
            inner = breakup_chunk(rec, validate_crc=True)
        except Exception as err:  # noqa: BLE001 - any damage inside a chunk
            inner = None
            report.bad_chunks += 1
            report.stop_reason = f'damaged chunk skipped ({err})'
        times = []
        for r in inner or ():
            take(fi, r)
            if isinstance(r, Message):
                times.append(r.log_time)
        if times:
            units.append(_Unit(min(times), seq, fi, start, True,
                               messages=len(times)))
            seq += len(times)
    elif isinstance(rec, Message):
        take(fi, rec)
        if loose is None or loose.messages >= UNIT_MESSAGES or \
                loose.size >= UNIT_BYTES:
            loose = _Unit(rec.log_time, seq, fi, start, False)
            units.append(loose)
        loose.first = min(loose.first, rec.log_time)
        loose.messages += 1
        loose.size += len(rec.data)
        seq += 1
    else:
        loose = None
        take(fi, rec)
    return loose, seq


def _unit_messages(fh, unit):
    """Pass 2: the messages of one unit, in their order, read again from ``fh`` (those of a
    cut chunk from the bytes pass 1 kept of it)."""
    if unit.partial:                       # a cut chunk's records: its schemas, channels too
        out = [r for r in _whole_records(unit.raw) if isinstance(r, Message)]
        if len(out) != unit.messages:
            raise ValueError(f'{len(out)} messages where the first reading found '
                             f'{unit.messages}')
        return out
    fh.seek(unit.offset)
    records = StreamReader(fh, skip_magic=True, emit_chunks=unit.chunk,
                           record_size_limit=1 << 30).records
    if unit.chunk:
        chunk = next(records)
        if not isinstance(chunk, Chunk):
            raise ValueError(f'a {type(chunk).__name__} record where a chunk was')
        out = [r for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
    else:
        out = [next(records) for _ in range(unit.messages)]
        if not all(isinstance(r, Message) for r in out):
            raise ValueError('other records where messages were')
    if len(out) != unit.messages:
        raise ValueError(f'{len(out)} messages where the first reading found {unit.messages}')
    return out


def _in_order(files, units, wanted):
    """(file index, message) in log-time order, ties in reading order: units are read in
    order of (first log time, first message); a message is let out once no unit still to be
    read can hold a smaller (log time, reading order) - every message of a unit is at least
    its (first, seq) - so only messages of units that overlap in time wait in the heap."""
    heap = []
    handles = {}
    try:
        for unit in sorted(units, key=lambda u: (u.first, u.seq)):
            bound = (unit.first, unit.seq)
            while heap and heap[0][:2] < bound:
                _, _, fi, m = heapq.heappop(heap)
                yield fi, m
            fh = handles.get(unit.fi)
            if fh is None:
                fh = handles[unit.fi] = open(files[unit.fi], 'rb')
            try:
                got = _unit_messages(fh, unit)
            except Exception as err:  # noqa: BLE001 - any difference from the first reading
                raise BagError(f'{files[unit.fi]}: changed while being repaired (a chunk read '
                               f'at first reads differently now: {err}); repair it again')\
                    from None
            for k, m in enumerate(got):
                if (unit.fi, m.channel_id) in wanted:
                    heapq.heappush(heap, (m.log_time, unit.seq + k, unit.fi, m))
        while heap:
            _, _, fi, m = heapq.heappop(heap)
            yield fi, m
    finally:
        for fh in handles.values():
            fh.close()


# rmw's enum values (rmw/types.h), as metadata versions up to 8 store the policies
POLICY_NAMES = {
    'history': ('system_default', 'keep_last', 'keep_all', 'unknown'),
    'reliability': ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available'),
    'durability': ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available'),
    'liveliness': ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
                   'best_available'),
}


def _v9_qos(text):
    """The offered QoS of a channel's metadata as metadata version 9 has them (string
    policies), whatever the version that wrote them: a Humble / Iron bag (v5 - v8) stores
    integer enums (``reliability: 2``), which a v9 metadata.yaml must not carry (rosbag2 reads
    the strings there: '2' is no policy).  None where there are none or they do not parse."""
    try:
        profiles = yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        return None
    if not isinstance(profiles, list) or not all(isinstance(p, dict) for p in profiles):
        return None
    out = []
    for p in profiles:
        p = dict(p)
        for key, names in POLICY_NAMES.items():
            value = p.get(key)
            if isinstance(value, int) and not isinstance(value, bool):
                p[key] = names[value] if 0 <= value < len(names) else 'unknown'
            elif isinstance(value, str):
                p[key] = value.lower()
        out.append(p)
    return out or None


ZSTD_MAGIC = b'\x28\xb5\x2f\xfd'


def _decompressed(data, topic, report):
    from backports import zstd
    try:
        out = zstd.decompress(bytes(data))
    except zstd.ZstdError as err:
        raise BagError(f'{report.source}: a message of {topic} is a damaged zstd frame '
                       f'(message compression): {err}') from None
    report.decompressed += 1
    return out


def salvage(path, out=None, overwrite=False):
    """Rebuild ``path`` (bag directory or .mcap file) into ``out`` (default ``path`` +
    '_repaired'); return a :class:`RepairReport`."""
    path = os.path.abspath(path)
    files = find_mcap(path)
    base = path[:-5] if path.endswith('.mcap') else path.rstrip('/')
    out = os.path.abspath(out or base + '_repaired')
    report = RepairReport(source=path, output=out)
    # Record ids are per file (split parts number their channels each on their own): every
    # id is kept with the index of its file.
    schemas, channels, copies, counts = {}, {}, {}, {}
    custom = [_custom_data_file(path)]         # the writer's last word, else the file's own

    def take(fi, rec):
        if isinstance(rec, Message):
            key = fi, rec.channel_id
            counts[key] = counts.get(key, 0) + 1
        elif isinstance(rec, Metadata) and rec.name == 'rosbag2' and custom[0] is None:
            found = _custom_data_text(rec.metadata.get('serialized_metadata'))
            if found is not None:
                custom.append(found)              # the last readable record wins
        elif isinstance(rec, Metadata) and rec.name == TOPICS_RECORD:
            for topic, text in rec.metadata.items():
                try:
                    info = json.loads(text)
                    copies[fi, int(info['channel_id'])] = dict(info, topic=topic)
                except (ValueError, KeyError, TypeError):
                    pass
        elif isinstance(rec, Schema):
            schemas[fi, rec.id] = rec
        elif isinstance(rec, Channel):
            channels[fi, rec.id] = rec

    units = _walk(files, report, take)
    # channel id -> (topic, type, qos, hash, schema, message encoding, schemaless); every
    # channel as it was written: its message encoding (json stays json), and a channel without
    # a schema (schema id 0, MCAP's self-describing encodings) stays without one
    topics = {}
    for cid, info in copies.items():
        sch = (info['schema_encoding'], info['schema'].encode('utf-8')) \
            if 'schema_encoding' in info else None
        topics[cid] = (info['topic'], info['type'], info.get('qos'), info.get('hash', ''), sch,
                       info.get('encoding', 'cdr'), bool(info.get('schemaless')))
    by_name = {sc.name: sc for sc in schemas.values()}
    for cid, ch in channels.items():
        schema = schemas.get((cid[0], ch.schema_id))
        schemaless = ch.schema_id == 0
        if schema is None and not schemaless and cid not in topics:
            report.dropped[ch.topic] = (counts.get(cid, 0), f'its schema record {ch.schema_id} '
                                        f'was lost: its type is not known')
            continue
        qos = _v9_qos(ch.metadata.get('offered_qos_profiles'))
        if schema is not None:
            type_name, sch = schema.name, (schema.encoding, schema.data)
        elif schemaless:
            type_name, sch = topics[cid][1] if cid in topics else '', None
        else:
            type_name, sch = topics[cid][1], topics[cid][4]
        topics[cid] = (ch.topic, type_name, qos if isinstance(qos, list) else None,
                       ch.metadata.get('topic_type_hash', ''), sch, ch.message_encoding,
                       schemaless)
    for cid, (topic, type_name, qos, thash, sch, enc, schemaless) in list(topics.items()):
        if sch is None and not schemaless:
            known = by_name.get(type_name)
            sch = (known.encoding, known.data) if known is not None else ('', b'')
            topics[cid] = (topic, type_name, qos, thash, sch, enc, schemaless)
    for cid, n in counts.items():
        if cid not in topics and cid not in channels:
            report.dropped[f'channel {cid[1]}' + (f' of {files[cid[0]]}' if len(files) > 1
                                                 else '')] = (n, 'its channel record was lost')
    if not topics:
        raise BagError(f'{path}: no intact channel record; nothing to salvage')
    if os.path.exists(out) and not overwrite:
        raise BagError(f'{out} exists already, not overwriting (--force replaces it)')
    if os.path.isfile(out):
        raise BagError(f'--out {out}: exists and is a file; expected a directory to create')
    if os.path.isdir(out):            # --force: only a bag, never one holding the input
        from ..outputs import replaceable_bag
        replaceable_bag(out, '--out', inputs=(path,))
    parent = os.path.dirname(out)
    try:
        os.makedirs(parent, exist_ok=True)
        tmp = tempfile.mkdtemp(prefix='.' + os.path.basename(out) + '.partial-', dir=parent)
    except OSError as err:
        raise BagError(f'{out}: cannot create the repaired bag: {err.strerror}') from None
    try:
        staged = os.path.join(tmp, os.path.basename(out))
        kept = next((c for c in reversed(custom) if c is not None), None)
        report.custom_data = kept or {}
        with BagWriter(staged, custom_data=kept) as bag:
            for _, (topic, type_name, qos, thash, sch, enc, schemaless) in \
                    sorted(topics.items()):
                bag.add_topic(topic, type_name, qos_profiles=qos, type_description_hash=thash,
                              schema=sch, message_encoding=enc, schemaless=schemaless)
            for f_index, m in _in_order(files, units, topics):
                topic = topics[f_index, m.channel_id][0]
                data = m.data
                if bytes(data[:4]) == ZSTD_MAGIC and topics[f_index, m.channel_id][5] == 'cdr':
                    # rosbag2's message compression (compression_mode message): each payload
                    # a zstd frame (a CDR payload starts with 0x00).  The new bag is not
                    # message-compressed: its payloads are the messages themselves
                    data = _decompressed(data, topic, report)
                bag.write(topic, data, m.log_time, m.publish_time)
                report.per_topic[topic] = report.per_topic.get(topic, 0) + 1
                report.messages += 1
        if os.path.exists(out):
            shutil.rmtree(out)
        os.rename(staged, out)
    except OSError as err:
        raise BagError(f'{out}: writing the repaired bag failed ({err.strerror}); nothing '
                       f'was left behind') from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return report
