"""The estimates a live tracker keeps for its closing report: the last ``maxlen`` rows, packed.

``order_tracker`` kept them in a ``deque`` of the rows of each batch's estimate array: one
numpy view per estimate, about 250 bytes for 64 bytes of data, so that a session at 50
estimates a second grew by 45 MB an hour up to its ``max_rows`` (200000 rows, 50 MB; 13 MB
of numbers).  Here they go into blocks of rows (a few thousand each, allocated as they fill,
the oldest dropped whole), 64 bytes an estimate of one order and a block's worth at most
beyond ``maxlen``.
"""
from collections import deque

import numpy as np

BLOCK = 4096     # rows per block


class RowBuffer:
    """The last ``maxlen`` rows of equal width pushed by :meth:`extend` (2-D arrays, a row
    per estimate), as one array by :meth:`array`.  ``maxlen`` 0 keeps nothing."""

    def __init__(self, maxlen, block=BLOCK):
        self.maxlen = int(maxlen)
        self.block = max(1, min(int(block), self.maxlen))
        self._blocks = deque()
        self._head = 0          # rows of the first block already dropped
        self._fill = 0          # rows used in the last block
        self._n = 0
        self._width = None

    def __len__(self):
        return self._n

    def __bool__(self):
        return self._n > 0

    def extend(self, rows):
        if self.maxlen == 0:
            return
        rows = np.asarray(rows, dtype=float)
        if rows.ndim == 1:
            rows = rows.reshape(1, -1)
        if not len(rows):
            return
        if self._width is None:
            self._width = rows.shape[1]
        elif rows.shape[1] != self._width:
            raise ValueError(f'rows of {rows.shape[1]} fields; this buffer holds rows of '
                             f'{self._width}')
        rows = rows[-self.maxlen:]
        i = 0
        while i < len(rows):
            if not self._blocks or self._fill == self.block:
                self._blocks.append(np.empty((self.block, self._width)))
                self._fill = 0
            k = min(self.block - self._fill, len(rows) - i)
            self._blocks[-1][self._fill:self._fill + k] = rows[i:i + k]
            self._fill += k
            self._n += k
            i += k
        excess = self._n - self.maxlen
        while excess > 0:
            first = (self._fill if len(self._blocks) == 1 else self.block) - self._head
            if excess >= first:               # the whole first block goes
                self._blocks.popleft()
                self._head = 0
                self._n -= first
                excess -= first
            else:
                self._head += excess
                self._n -= excess
                excess = 0

    def array(self):
        """The rows kept, oldest first, as one (n, width) array (a copy)."""
        if not self._n:
            return np.zeros((0, self._width or 0))
        parts = list(self._blocks)
        last = len(parts) - 1
        out = [b[(self._head if j == 0 else 0):(self._fill if j == last else self.block)]
               for j, b in enumerate(parts)]
        return np.concatenate(out)
