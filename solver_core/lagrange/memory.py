"""Untouched memory for the value tensors, in small pages.

numpy asks the kernel for huge pages on large arrays (madvise), and where the kernel has none free it
compacts memory at the first touch (THP defrag `madvise`): 1.3 s for the 0.6 GB of slices of a 5 s
solve at 1000 Irish cars, against 0.17-0.33 s in small pages, with the backward passes no slower
(0.14-0.17 s a waited-steps DP either way; 2026-12-17).
"""

from __future__ import annotations

import mmap
import sys
import threading
import weakref
from contextlib import suppress

import numpy as np

#: Whether `fresh_memory` maps small pages (else numpy's own allocation).
SMALL_PAGES = True
#: Smaller arrays are numpy's own (below the 4 MiB from which numpy asks for huge pages): the local
#: search's engines, about 1 MB each and mostly used once, had spent 1.7 ms each on the first touch of
#: a mapping of their own (0.72 s of a 4 s search at 1000 Irish cars), where numpy's allocator hands
#: back memory already touched. Memory wiped on fork is mapped whatever its size.
OWN_MAP_BYTES = 4 * 2**20
#: Filled arrays' mappings of at most RECYCLE_MAX_BYTES are kept once no array uses them (up to
#: RECYCLE_BYTES in all) and handed to the next fill of that size: the local search builds an engine for
#: nearly every batch it re-plans, and each new mapping's pages had cost 3 ms (0.55 s of a 4 s search at
#: 1000 Irish cars).
RECYCLE_MAX_BYTES = 32 * 2**20
RECYCLE_BYTES = 64 * 2**20
_recycled: dict[int, list[mmap.mmap]] = {}
#: Linux's MADV_WIPEONFORK (since 4.14), which Python's mmap module names only from 3.12.
_WIPEONFORK = 18 if sys.platform.startswith("linux") else None
#: Linux's MADV_POPULATE_WRITE (since 5.14): the pages made at once, in one call, instead of one fault
#: each at the first touch (0.31-0.37 s against 0.43-0.44 s for the 0.7 GB of slices of a 5 s solve at
#: 1000 Irish cars, AMD EPYC, 2026-12-18).
_POPULATE_WRITE = 23 if sys.platform.startswith("linux") else None


def fresh_memory(shape: int | tuple[int, ...], dtype: np.dtype | type, *, fill: float | None = None,
                 wipe_on_fork: bool = False, populate: bool = False) -> np.ndarray:
    """An array of `shape` and `dtype`, in small pages (SMALL_PAGES) from OWN_MAP_BYTES on or where
    wiped, untouched, or filled with `fill`. Its pages are made at once (MADV_POPULATE_WRITE) with
    `populate` or a fill: memory about to be written whole. A filled array may get the mapping of one
    no longer used (RECYCLE_MAX_BYTES). With `wipe_on_fork` a forked child sees zeros there instead of
    sharing the pages: for memory no child reads, whose next fill in this process would otherwise copy
    every page the child shares (0.24 s against 0.06 s for 0.4 GB)."""
    size = int(np.prod(shape))
    populate = populate or fill is not None
    recyclable = fill is not None and not wipe_on_fork
    out = _recycled_array(size, dtype) if recyclable else None
    if out is None:
        out = _untouched(size, dtype, wipe_on_fork=wipe_on_fork, populate=populate)
        mem = out.base.obj if isinstance(out.base, memoryview) else out.base  # frombuffer's: a view of it
        if recyclable and isinstance(mem, mmap.mmap) and out.nbytes <= RECYCLE_MAX_BYTES:
            weakref.finalize(out, _give_back, mem)
    if fill is not None:
        out.fill(fill)
    return out.reshape(shape)


def _recycled_array(size: int, dtype: np.dtype | type) -> np.ndarray | None:
    """`size` elements in a kept mapping of that many bytes (its old values in it), or None."""
    try:
        mem = _recycled.get(size * np.dtype(dtype).itemsize, []).pop()
    except IndexError:  # none kept of that size (or another thread took the last one)
        return None
    out = np.frombuffer(mem, dtype=dtype, count=size)
    weakref.finalize(out, _give_back, mem)
    return out


def _give_back(mem: mmap.mmap) -> None:
    """Keep the mapping of an array no longer used, while the kept ones stay within RECYCLE_BYTES."""
    if sum(len(m) for ms in _recycled.values() for m in ms) + len(mem) <= RECYCLE_BYTES:
        _recycled.setdefault(len(mem), []).append(mem)


def _untouched(size: int, dtype: np.dtype | type, *, wipe_on_fork: bool, populate: bool) -> np.ndarray:
    """`size` elements, mapped as `fresh_memory` says (with `populate` its pages made, zero)."""
    nbytes = size * np.dtype(dtype).itemsize
    own = not SMALL_PAGES or nbytes == 0 or (nbytes < OWN_MAP_BYTES and not wipe_on_fork)
    if own or not hasattr(mmap, "MAP_ANONYMOUS"):  # (Windows: numpy's own)
        return np.empty(size, dtype=dtype)
    mem = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    advice = [getattr(mmap, "MADV_NOHUGEPAGE", None)]
    if wipe_on_fork:
        advice.append(getattr(mmap, "MADV_WIPEONFORK", _WIPEONFORK))
    if populate:  # after the page size is chosen (MAP_POPULATE would make them before the advice)
        advice.append(getattr(mmap, "MADV_POPULATE_WRITE", _POPULATE_WRITE))
    for a in advice:
        if a is not None:
            with suppress(OSError):  # a kernel without it: its default
                mem.madvise(a)
    return np.frombuffer(mem, dtype=dtype, count=size)


#: Value tensors of engines no longer used (`keep_tensor`), by shape and dtype, up to TENSOR_POOL_BYTES
#: in all, handed to the next engine of that shape as they are (`reused_tensor`): their level padding
#: is still INF (no pass writes it) and a pass writes every other state it or a walk reads before
#: reading it, so what they hold there is never used. The local search builds an engine for nearly
#: every batch it re-plans, and filling each one's tensors with INF took 0.22 ms (0.9 s of a 12 s
#: search at 2000 Irish cars).
TENSOR_POOL_BYTES = 64 * 2**20
_tensor_pool: dict[tuple[tuple[int, ...], str], list[np.ndarray]] = {}
_tensor_pool_bytes = [0]  # what the pool holds
_tensor_pool_lock = threading.Lock()


def reused_tensor(shape: tuple[int, ...], dtype: np.dtype | type) -> np.ndarray | None:
    """A value tensor of `shape` and `dtype` an engine no longer uses (`keep_tensor`), or None."""
    with _tensor_pool_lock:
        kept = _tensor_pool.get((shape, np.dtype(dtype).str))
        if not kept:
            return None
        tensor = kept.pop()
        _tensor_pool_bytes[0] -= tensor.nbytes
        return tensor


def keep_tensor(tensor: np.ndarray) -> None:
    """Keep an engine's value tensor for the next engine of its shape, while the pool has room and the
    tensor is a small one (at most RECYCLE_MAX_BYTES: a batch's, not a whole problem's, whose pages
    are better freed for the slices that come after it)."""
    if tensor.nbytes > RECYCLE_MAX_BYTES:
        return
    with _tensor_pool_lock:
        if _tensor_pool_bytes[0] + tensor.nbytes <= TENSOR_POOL_BYTES:
            _tensor_pool.setdefault((tensor.shape, tensor.dtype.str), []).append(tensor)
            _tensor_pool_bytes[0] += tensor.nbytes


def release_tensors() -> None:
    """Drop every pooled value tensor (`keep_tensor`)."""
    with _tensor_pool_lock:
        _tensor_pool.clear()
        _tensor_pool_bytes[0] = 0
