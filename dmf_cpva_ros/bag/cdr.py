"""Exact CDR (XCDR1, little endian) for std_msgs/msg/Float64MultiArray, without rclpy.

Layout after the 4-byte encapsulation header (alignment counted from its end)::

    uint32 n_dims; n_dims x (string label, uint32 size, uint32 stride); uint32 data_offset;
    uint32 n; <pad to 8>; float64[n]

No trailing padding is written (strict readers reject it).
"""
import struct

import numpy as np

from ..errors import BagError

HEADER = b'\x00\x01\x00\x00'


def _pad(buf, align):
    buf.extend(b'\x00' * ((-len(buf)) % align))


def encode_f64_array(data, dims=()):
    """Serialize a Float64MultiArray: ``data`` (flattened row-major), ``dims`` a sequence of
    (label, size, stride)."""
    body = bytearray()
    body += struct.pack('<I', len(dims))
    for label, size, stride in dims:
        raw = label.encode('utf-8') + b'\x00'
        _pad(body, 4)
        body += struct.pack('<I', len(raw)) + raw
        _pad(body, 4)
        body += struct.pack('<II', int(size), int(stride))
    _pad(body, 4)
    arr = np.ascontiguousarray(data, dtype='<f8').ravel()
    body += struct.pack('<II', 0, arr.size)
    _pad(body, 8)
    body += arr.tobytes()
    return HEADER + bytes(body)


def encode_rows(rows, labels=('row', 'sample')):
    """A 2-D array (rows x samples) as a Float64MultiArray with two labelled dims."""
    rows = np.asarray(rows, dtype=float)
    if rows.ndim != 2:
        raise BagError('encode_rows: expected a 2-D array')
    r, n = rows.shape
    return encode_f64_array(rows, ((labels[0], r, r * n), (labels[1], n, n)))


def decode_f64_array(raw):
    """Parse a Float64MultiArray; returns (data ndarray, [(label, size, stride), ...])."""
    mv = memoryview(raw)
    if len(mv) < 12 or bytes(mv[:2]) != b'\x00\x01':
        raise BagError('not a little-endian CDR message')
    pos = 4

    def align(p, a):
        return p + ((-(p - 4)) % a)

    def u32(p):
        return struct.unpack_from('<I', mv, p)[0]

    try:
        n_dims = u32(pos)
        pos += 4
        dims = []
        for _ in range(n_dims):
            pos = align(pos, 4)
            ln = u32(pos)
            pos += 4
            label = bytes(mv[pos:pos + ln - 1]).decode('utf-8')
            pos += ln
            pos = align(pos, 4)
            size, stride = struct.unpack_from('<II', mv, pos)
            pos += 8
            dims.append((label, size, stride))
        pos = align(pos, 4)
        pos += 4                                   # data_offset
        n = u32(pos)
        pos += 4
        pos = align(pos, 8)
        if pos + 8 * n > len(mv):
            raise BagError('truncated Float64MultiArray')
        data = np.frombuffer(mv[pos:pos + 8 * n], dtype='<f8').copy()
    except struct.error:
        raise BagError('truncated Float64MultiArray') from None
    return data, dims


def decode_rows(raw):
    """Inverse of :func:`encode_rows`: (rows x samples) array and the dim labels."""
    data, dims = decode_f64_array(raw)
    if len(dims) == 2 and dims[0][1] * dims[1][1] == data.size:
        return data.reshape(dims[0][1], dims[1][1]), (dims[0][0], dims[1][0])
    return data.reshape(1, -1), ()
