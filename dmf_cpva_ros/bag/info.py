"""``dmf-cpva bag info``: the summary ``ros2 bag info`` prints (rosbag2_py
``format_bag_metadata.cpp``), for any bag :class:`BagReader` opens.

Service-event topics (``/srv/_service_event``, type ``pkg/srv/T_Event``) are listed under
``Service information`` as Jazzy does, the other topics under ``Topic information``.
"""
import datetime as dt

from .reader import EVENT_SUFFIX, BagReader


def format_size(n):
    size, units, i = float(n), ('B', 'KiB', 'MiB', 'GiB', 'TiB'), 0
    while size >= 1024 and i < 4:
        size /= 1024
        i += 1
    return f'{size:.0f} {units[i]}' if i == 0 else f'{size:.1f} {units[i]}'


def format_seconds(ns):
    return f'{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}'


def format_time(ns, utc=False):
    tz = dt.timezone.utc if utc else None
    t = dt.datetime.fromtimestamp(ns // 1_000_000_000, tz=tz)
    if not utc:
        t = t.astimezone()
    day = f'{t.day:2d}'
    return (f'{t:%b} {day} {t:%Y} {t:%H:%M:%S}.{ns % 1_000_000_000:09d} '
            f'({format_seconds(ns)})')


def _rows(label, lines):
    """The first line after the label, the others aligned under it."""
    if not lines:
        return [label]
    return [label + lines[0]] + [' ' * len(label) + ln for ln in lines[1:]]


def format_info(path, utc=False):
    with BagReader(path) as bag:
        topics, services = [], []
        every = list(bag.topic_info.values()) + list(bag.other_topics.values())
        for t in sorted(every, key=lambda t: t.name):
            if t.service_event:
                name = t.name[:-len(EVENT_SUFFIX)] if t.name.endswith(EVENT_SUFFIX) else t.name
                typ = t.type[:-len('_Event')] if t.type.endswith('_Event') else t.type
                services.append(f'Service: {name} | Type: {typ} | Event Count: {t.count} | '
                                f'Serialization Format: {t.serialization_format}')
            else:
                topics.append(f'Topic: {t.name} | Type: {t.type} | Count: {t.count} | '
                              f'Serialization Format: {t.serialization_format}')
        start = bag.start_ns if bag.message_count else 0
        end = bag.end_ns if bag.message_count else 0
        lines = ['']
        lines += _rows('Files:             ', bag.files)
        lines += [
            f'Bag size:          {format_size(bag.bag_size)}',
            f'Storage id:        {bag.storage_id}',
            f'ROS Distro:        {bag.ros_distro or "unknown"}',
            f'Duration:          {format_seconds(end - start)}s',
            f'Start:             {format_time(start, utc)}',
            f'End:               {format_time(end, utc)}',
            f'Messages:          {bag.message_count}',
        ]
        lines += _rows('Topic information: ', topics)
        lines.append(f'Service:           {len(services)}')
        lines += _rows('Service information: ', services)
    return '\n'.join(lines) + '\n'
