"""LZF compression (Marc Lehmann's liblzf format, used by PCL's `binary_compressed` PCD bodies), compiled with numba.

Stream format: a control byte c < 32 starts a literal run of c + 1 bytes; otherwise L = c >> 5 (7 means "add the
next byte"), and with the next byte b the back reference copies L + 2 bytes from `((c & 31) << 8) + b + 1` bytes
back in the output (byte by byte, so it may overlap what it writes: runs). Offsets reach 8192 bytes, lengths 264.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_MAX_LITERAL = 32
_MAX_OFFSET = 1 << 13
_MAX_REF = (1 << 8) + (1 << 3) + 1  # lengths 3 .. 264
_HASH_LOG = 14

ERR_TRUNCATED, ERR_OVERFLOW, ERR_BEFORE_START = -1, -2, -3


class LzfError(ValueError):
    """A corrupt or truncated LZF stream; `offset` is the input byte where decoding failed."""

    def __init__(self, message: str, offset: int):
        super().__init__(message)
        self.offset = offset


@njit(cache=True, nogil=True)
def _decompress(src, dst):
    n, m = len(src), len(dst)
    ip = 0
    op = 0
    while ip < n:
        c = np.int64(src[ip])
        start = ip
        ip += 1
        if c < 32:
            length = c + 1
            if ip + length > n:
                return ERR_TRUNCATED, start, op
            if op + length > m:
                return ERR_OVERFLOW, start, op
            dst[op : op + length] = src[ip : ip + length]
            ip += length
            op += length
        else:
            length = c >> 5
            if ip >= n:
                return ERR_TRUNCATED, start, op
            if length == 7:
                length += np.int64(src[ip])
                ip += 1
                if ip >= n:
                    return ERR_TRUNCATED, start, op
            ref = op - ((c & 0x1F) << 8) - 1 - np.int64(src[ip])
            ip += 1
            length += 2
            if op + length > m:
                return ERR_OVERFLOW, start, op
            if ref < 0:
                return ERR_BEFORE_START, start, op
            for _ in range(length):  # byte by byte: an overlapping reference repeats a run
                dst[op] = dst[ref]
                op += 1
                ref += 1
    return op, ip, op


@njit(cache=True, nogil=True, inline="always")
def _hash(src, i):
    v = (np.uint32(src[i]) << 16) | (np.uint32(src[i + 1]) << 8) | np.uint32(src[i + 2])
    return np.int64(((v * np.uint32(2654435761)) >> np.uint32(32 - _HASH_LOG)) & np.uint32((1 << _HASH_LOG) - 1))


@njit(cache=True, nogil=True)
def _compress(src, dst):
    n = len(src)
    table = np.full(1 << _HASH_LOG, -1, dtype=np.int64)
    op = 1  # room for the first literal run's control byte
    lit = 0
    ip = 0
    while ip < n:
        matched = 0
        if ip + 2 < n:
            h = _hash(src, ip)
            ref = table[h]
            table[h] = ip
            if ref >= 0 and ip - ref - 1 < _MAX_OFFSET:
                if src[ref] == src[ip] and src[ref + 1] == src[ip + 1] and src[ref + 2] == src[ip + 2]:
                    limit = min(_MAX_REF - 1, n - ip)
                    length = 3
                    while length < limit and src[ref + length] == src[ip + length]:
                        length += 1
                    matched = length
        if matched:
            if lit:
                dst[op - lit - 1] = lit - 1
            else:
                op -= 1  # the reserved control byte is not needed
            off = ip - ref - 1
            code = matched - 2
            if code < 7:
                dst[op] = (off >> 8) + (code << 5)
                op += 1
            else:
                dst[op] = (off >> 8) + (7 << 5)
                dst[op + 1] = code - 7
                op += 2
            dst[op] = off & 0xFF
            op += 1
            for k in range(ip + 1, min(ip + matched, n - 2)):
                table[_hash(src, k)] = k
            ip += matched
            lit = 0
            op += 1
        else:
            dst[op] = src[ip]
            op += 1
            ip += 1
            lit += 1
            if lit == _MAX_LITERAL:
                dst[op - lit - 1] = lit - 1
                lit = 0
                op += 1
    if lit:
        dst[op - lit - 1] = lit - 1
    else:
        op -= 1
    return op


def lzf_decompress(data: bytes | np.ndarray, size: int) -> np.ndarray:
    """Decode an LZF stream into exactly `size` bytes (uint8 array); LzfError when it is corrupt, truncated or
    decodes to another size."""
    src = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.view(np.uint8)
    dst = np.empty(int(size), dtype=np.uint8)
    status, where, written = _decompress(src, dst)
    if status == ERR_TRUNCATED:
        raise LzfError(f"LZF stream ends inside the token at byte {where}", where)
    if status == ERR_OVERFLOW:
        raise LzfError(f"LZF stream decodes to more than the {size} bytes announced (token at byte {where})", where)
    if status == ERR_BEFORE_START:
        raise LzfError(f"LZF back reference before the start of the output (token at byte {where})", where)
    if status != size:
        raise LzfError(f"LZF stream decodes to {written} bytes, {size} announced", where)
    return dst


def lzf_compress(data: bytes | np.ndarray) -> bytes:
    """Encode bytes as an LZF stream (greedy matches through a 3-byte hash table, like liblzf)."""
    src = (
        np.frombuffer(data, dtype=np.uint8)
        if not isinstance(data, np.ndarray)
        else np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    )
    if len(src) == 0:
        return b""
    dst = np.empty(len(src) + len(src) // _MAX_LITERAL + 16, dtype=np.uint8)
    return dst[: _compress(src, dst)].tobytes()
