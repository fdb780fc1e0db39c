"""Message definitions and type hashes as rosbag2 (Jazzy) stores them.

The schema text is the root ``.msg`` verbatim, then each dependency, depth-first, sorted and
deduplicated: ``"\\n" + "=" * 80 + "\\nMSG: <pkg/Type as written>\\n" + text`` (rosbag2_cpp
``local_message_definition_source.cpp``).  The type hash is ``type_hashes[0].hash_string`` of
the package's ``share/<pkg>/msg/<Type>.json``.
"""
import json
import os
import re
import sys

from ..errors import BagError

PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
              'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
DEP_RE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
SEPARATOR = '=' * 80


def share_dirs():
    dirs = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    dirs.append(sys.prefix)
    return [os.path.join(d, 'share') for d in dirs]


def _find(pkg, name, ext):
    for share in share_dirs():
        path = os.path.join(share, pkg, 'msg', f'{name}.{ext}')
        if os.path.isfile(path):
            return path
    return None


def split_type(type_name):
    """'std_msgs/msg/Float64MultiArray' or 'std_msgs/Float64MultiArray' -> (pkg, name)."""
    parts = type_name.split('/')
    if len(parts) == 3 and parts[1] == 'msg':
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise BagError(f'message type {type_name!r}: expected pkg/msg/Type')


def msg_text(pkg, name):
    path = _find(pkg, name, 'msg')
    if path is None:
        raise BagError(f'no definition for {pkg}/msg/{name} in {", ".join(share_dirs())}')
    with open(path, encoding='utf-8') as fh:
        return fh.read()


def dependencies(text, pkg):
    deps = set()
    for m in DEP_RE.finditer(text):
        typ = m.group(1)
        if typ in PRIMITIVES:
            continue
        deps.add(typ if '/' in typ else f'{pkg}/{typ}')
    return sorted(deps)


def definition(type_name):
    """The full ros2msg schema text of ``type_name``."""
    pkg, name = split_type(type_name)
    seen = set()

    def expand(pkg_, name_):
        text = msg_text(pkg_, name_)
        out = text
        for dep in dependencies(text, pkg_):
            if dep in seen:
                continue
            seen.add(dep)
            dpkg, dname = split_type(dep)
            out += '\n' + SEPARATOR + '\nMSG: ' + dep + '\n' + expand(dpkg, dname)
        return out

    return expand(pkg, name)


def type_hash(type_name):
    """'RIHS01_<hex>' from the package's type description, or '' if none is installed."""
    pkg, name = split_type(type_name)
    path = _find(pkg, name, 'json')
    if path is None:
        return ''
    with open(path, encoding='utf-8') as fh:
        data = json.load(fh)
    try:
        return data['type_hashes'][0]['hash_string']
    except (KeyError, IndexError):
        return ''
