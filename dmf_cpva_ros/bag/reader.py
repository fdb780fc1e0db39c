"""Reading rosbag2 MCAP bag directories (ours or any rosbag2 Jazzy bag with cdr messages)."""
import os

from mcap.exceptions import McapError
from mcap.reader import make_reader
import numpy as np
import yaml

from ..errors import BagError
from .cdr import decode_rows


class BagReader:
    """A bag directory: ``metadata.yaml`` plus its MCAP file(s).

    >>> with BagReader('bags/idle_dmf') as bag:
    ...     for topic, type_name, raw, log_ns, pub_ns in bag.messages(['/dmf/speeds']):
    ...         ...
    """

    def __init__(self, path):
        self.path = os.path.abspath(str(path))
        if not os.path.isdir(self.path):
            raise BagError(f'{self.path}: not a bag directory')
        meta_path = os.path.join(self.path, 'metadata.yaml')
        if not os.path.isfile(meta_path):
            raise BagError(f'{self.path}: metadata.yaml is missing (an unfinished recording?); '
                           f'salvage it with "dmf-cpva bag repair {self.path}"')
        try:
            with open(meta_path, encoding='utf-8') as fh:
                meta = yaml.safe_load(fh)
            info = meta['rosbag2_bagfile_information']
            version = int(info['version'])
            files = [f['path'] if isinstance(f, dict) else f for f in info.get('files') or []]
            files = files or list(info['relative_file_paths'])
            self.topics = {t['topic_metadata']['name']: t['topic_metadata']['type']
                           for t in info.get('topics_with_message_count') or []}
            self.message_count = int(info['message_count'])
        except (yaml.YAMLError, KeyError, TypeError, ValueError) as err:
            raise BagError(f'{meta_path}: not a rosbag2 metadata file ({err!r})') from None
        if version > 9:
            raise BagError(f'{meta_path}: version {version}; this reader knows up to 9')
        if info.get('storage_identifier') != 'mcap':
            raise BagError(f'{meta_path}: storage {info.get("storage_identifier")!r}; '
                           f'only mcap bags are supported')
        self.files = [os.path.join(self.path, f) for f in files]
        for f in self.files:
            if not os.path.isfile(f):
                raise BagError(f'{self.path}: {os.path.basename(f)} listed in metadata.yaml '
                               f'is missing')
        self.info = info

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def messages(self, topics=None):
        """Yield (topic, type, raw CDR bytes, log_time ns, publish_time ns) in log-time order."""
        wanted = set(topics) if topics else None
        if wanted:
            missing = wanted - set(self.topics)
            if missing:
                raise BagError(f'{self.path}: no topic {", ".join(sorted(missing))}; the bag has '
                               f'{", ".join(sorted(self.topics)) or "no topics"}')
        for path in self.files:
            try:
                with open(path, 'rb') as fh:
                    reader = make_reader(fh)
                    for schema, channel, msg in reader.iter_messages(
                            topics=list(wanted) if wanted else None, log_time_order=True):
                        if channel.message_encoding != 'cdr':
                            raise BagError(f'{path}: topic {channel.topic} uses '
                                           f'{channel.message_encoding!r}, not cdr')
                        yield (channel.topic, schema.name if schema else '', msg.data,
                               msg.log_time, msg.publish_time)
            except (McapError, ValueError, EOFError, OSError) as err:
                raise BagError(f'{path}: damaged MCAP file ({err or type(err).__name__}); '
                               f'salvage the intact '
                               f'messages with "dmf-cpva bag repair {self.path}"') from None


def read_rows(path, topic):
    """All messages of a Float64MultiArray topic as (log_ns array, [rows arrays], labels)."""
    times, rows, labels = [], [], ()
    with BagReader(path) as bag:
        if topic not in bag.topics:
            raise BagError(f'{path}: no topic {topic}; the bag has '
                           f'{", ".join(sorted(bag.topics))}')
        if bag.topics[topic] != 'std_msgs/msg/Float64MultiArray':
            raise BagError(f'{path}: {topic} is {bag.topics[topic]}, expected '
                           f'std_msgs/msg/Float64MultiArray')
        for _, _, raw, log_ns, _ in bag.messages([topic]):
            r, labels = decode_rows(raw)
            times.append(log_ns)
            rows.append(r)
    return np.array(times, dtype=np.int64), rows, labels


def read_speed_topic(path, topic, channel=0):
    """Samples of a speed-batch topic (rows t_s, omega..., flags...; see README) as
    (t [s], omega [rad/s], flags) of channel ``channel``."""
    from ..topics import unpack_speeds
    _, batches, _ = read_rows(path, topic)
    if not batches:
        raise BagError(f'{path}: topic {topic} has no messages')
    t, omega, flags = unpack_speeds(np.concatenate(batches, axis=1))
    if not 0 <= channel < omega.shape[0]:
        raise BagError(f'{topic}: channel {channel}; the topic carries {omega.shape[0]}')
    return t, omega[channel], flags[channel]
