"""Exact CDR (XCDR1, little endian) for std_msgs/msg/Float64MultiArray, without rclpy; read in
either byte order (plain CDR 0x0001 little, 0x0000 big endian).

Layout after the 4-byte encapsulation header (alignment counted from its end)::

    uint32 n_dims; n_dims x (string label, uint32 size, uint32 stride); uint32 data_offset;
    uint32 n; <pad to 8>; float64[n]

No trailing padding is written (strict readers reject it).
"""
import struct

import numpy as np

from ..errors import BagError

FLOAT_ARRAY = 'std_msgs/msg/Float64MultiArray'   # the type of every stream of the contract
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
    """Parse a Float64MultiArray; returns (data ndarray, [(label, size, stride), ...]).  The
    ``layout.data_offset`` values other writers may put before the array are dropped: ``data``
    starts at the array's first element, as the layout describes it."""
    mv = memoryview(raw)
    if len(mv) < 12:
        raise BagError('not a CDR message (shorter than a Float64MultiArray can be)')
    if bytes(mv[:2]) not in (b'\x00\x00', b'\x00\x01'):
        raise BagError(f'CDR encapsulation 0x{bytes(mv[:2]).hex()} is not supported (XCDR2 or a '
                       f'parameter list); expected plain CDR, 0x0001 (little endian) or 0x0000 '
                       f'(big endian)')
    # big-endian CDR (a big-endian host's DDS; rosbags serializes it too) read as well
    e = '<' if mv[1] == 1 else '>'
    pos = 4

    def align(p, a):
        return p + ((-(p - 4)) % a)

    def u32(p):
        return struct.unpack_from(e + 'I', mv, p)[0]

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
            size, stride = struct.unpack_from(e + 'II', mv, pos)
            pos += 8
            dims.append((label, size, stride))
        pos = align(pos, 4)
        offset = u32(pos)                          # layout.data_offset: values before the array
        pos += 4
        n = u32(pos)
        pos += 4
        pos = align(pos, 8)
        if pos + 8 * n > len(mv):
            raise BagError('truncated Float64MultiArray')
        if offset > n:
            raise BagError(f'Float64MultiArray: layout.data_offset {offset} is beyond its {n} '
                           f'values')
        data = np.frombuffer(mv[pos + 8 * offset:pos + 8 * n], dtype=e + 'f8').astype(float)
    except struct.error:
        raise BagError('truncated Float64MultiArray') from None
    return data, dims


def decode_rows(raw):
    """Inverse of :func:`encode_rows`: (rows x samples) array and the dim labels.

    Layouts as other writers fill them: two dims (rows, samples) with the rows contiguous, or
    padded (``dim[1].stride`` > ``dim[1].size``: row i starts at ``i * dim[1].stride``, the
    MultiArrayLayout convention); strides left 0 or wrong where the sizes match the data; one
    dim, or an empty ``layout.dim`` (a flat array: one row, no labels).  A layout that does not
    describe the data, or one of more than two dims, is a :class:`BagError` naming both."""
    data, dims = decode_f64_array(raw)
    if not dims:
        return data.reshape(1, -1), ()
    sizes = ' x '.join(f'{size} ({label or "unlabelled"})' for label, size, _ in dims)
    if len(dims) > 2:
        raise BagError(f'Float64MultiArray of {len(dims)} dims ({sizes}); expected rows x '
                       f'samples (at most 2 dims)')
    if len(dims) == 1:
        rows, n, stride = 1, dims[0][1], dims[0][1]
    else:
        rows, n, stride = dims[0][1], dims[1][1], dims[1][2]
    labels = tuple(d[0] for d in dims) if len(dims) == 2 else ()
    if rows * n == data.size:
        return data.reshape(rows, n), labels
    if rows and stride > n and (rows - 1) * stride + n <= data.size:
        return np.lib.stride_tricks.as_strided(
            data, (rows, n), (8 * stride, 8), writeable=False).copy(), labels
    raise BagError(f'Float64MultiArray layout {sizes} does not match its {data.size} values')
