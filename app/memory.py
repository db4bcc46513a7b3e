"""Handing freed memory back to the system (glibc keeps freed heap pages otherwise), and
fewer heaps for the server's many request threads."""

from __future__ import annotations

import ctypes
import functools
import gc
import os

MALLOC_ARENAS = 2  # glibc heaps shared by the server's threads (default: 8 per core)
M_ARENA_MAX = -8  # mallopt's parameter number for it


@functools.cache
def _libc():
    """The C library's symbols, as this process has them loaded (no ``find_library``: it
    starts ``ldconfig`` at each call)."""
    try:
        return ctypes.CDLL(None)
    except OSError:
        return None


def limit_malloc_arenas() -> None:
    """Let the server's many request threads share MALLOC_ARENAS heaps, so memory freed by
    one thread can be reused by another and handed back (call before threads start; a no-op
    without glibc or when MALLOC_ARENA_MAX is set)."""
    libc = _libc()
    if libc is not None and hasattr(libc, "mallopt") and "MALLOC_ARENA_MAX" not in os.environ:
        libc.mallopt(M_ARENA_MAX, MALLOC_ARENAS)


def give_back_memory() -> None:
    """Collect garbage and return free heap pages to the system where glibc allows it."""
    gc.collect()
    libc = _libc()
    if libc is not None and hasattr(libc, "malloc_trim"):
        libc.malloc_trim(0)
