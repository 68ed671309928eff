"""Run a solve in a forked child with a hard wall-clock limit (HiGHS presolve ignores its own
time limit; a process can be killed, a thread cannot)."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import traceback
from collections.abc import Callable
from typing import Any


class DeadlineExceeded(RuntimeError):
    """The child did not answer within its wall-clock limit and was killed."""


def _child(conn: Any, fn: Callable[[], Any]) -> None:
    # Solver libraries print banners on stdout (HiGHS does in its constructor); the child's
    # answer goes through the pipe, so its stdout is silenced to keep the parent's output clean.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    try:
        conn.send(("ok", fn()))
    except BaseException as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    finally:
        conn.close()


def call_with_deadline(fn: Callable[[], Any], seconds: float) -> Any:
    """Return fn() computed in a forked child, or raise DeadlineExceeded after `seconds`.

    The child inherits the parent's memory (fork), so fn may close over large unpicklable objects;
    only its result is pickled back. Without fork (not Linux/macOS) fn runs inline.
    """
    if "fork" not in mp.get_all_start_methods() or os.environ.get("EVSCHED_NO_FORK"):
        return fn()
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, fn), daemon=True)
    proc.start()
    child.close()
    try:
        if not parent.poll(seconds):
            raise DeadlineExceeded(f"no answer within {seconds:.1f} s")
        tag, payload = parent.recv()
    except EOFError as exc:
        raise RuntimeError("solver process died without an answer") from exc
    finally:
        if proc.is_alive():
            os.kill(proc.pid, signal.SIGKILL)
        proc.join(5)
        parent.close()
    if tag == "error":
        raise RuntimeError(payload)
    return payload
