"""The waited-steps slices computed on two threads at once, as a wavefront over (slice, step).

Slice s at step k reads slice s + 1 at step k + 1 only (a wait) and its own later steps, so slice
s can follow slice s + 1 a span of steps behind it: one thread computes the slices cap, cap - 2, ...,
the other cap - 1, cap - 3, ..., each span of SPAN steps once the slice above has passed it. The
compiled passes release the GIL. Two passes at once on this 2-core VM take 1.7-1.9 times less than
one after the other (Irish 1000 cars, 64 groups: 11 slices in 63 ms against 118 ms, 17 in 98 against
164), and the values are the same bit for bit (each state is computed from the same inputs).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

#: Steps a thread computes before the slice below it may follow (a span's pass is a kernel call).
SPAN = 4


class _Stopped(Exception):
    """The other thread failed or the caller stopped the pass: this one ends too."""


def pipelined_slices(cap: int, horizon: int, compute: Callable[[int, int, int], None],
                     slice_done: Callable[[int], bool] | None = None) -> bool:
    """Run `compute(s, k_top, k_low)` (slice s at steps k_low..k_top-1, its steps from k_top on
    already done) for s = cap..0 on two threads, each span of slice s < cap after slice s + 1 has
    done it. `slice_done(s)` is called on this thread after this thread finishes slice s; returning
    True stops both threads. Returns whether every slice was computed (False: stopped). An exception
    in either thread stops both and is raised here."""
    done = [horizon] * (cap + 2)  # per slice, the first step computed so far (horizon: none)
    done[cap + 1] = -1  # slice cap waits for no slice above it
    cond = threading.Condition()
    failed: list[BaseException] = []
    stopped = [False]

    def work(first: int, on_done: Callable[[int], bool] | None) -> None:
        try:
            for s in range(first, -1, -2):
                for k_top in range(horizon, 0, -SPAN):
                    k_low = max(0, k_top - SPAN)
                    with cond:
                        while done[s + 1] > k_low and not stopped[0]:
                            cond.wait()
                        if stopped[0]:
                            raise _Stopped
                    compute(s, k_top, k_low)
                    with cond:
                        done[s] = k_low
                        cond.notify_all()
                if on_done is not None and on_done(s):
                    with cond:
                        stopped[0] = True
                        cond.notify_all()
                    raise _Stopped
        except _Stopped:
            pass
        except BaseException as exc:
            with cond:
                failed.append(exc)
                stopped[0] = True
                cond.notify_all()

    helper = threading.Thread(target=work, args=(cap - 1, None), daemon=True)  # no slice at cap 0
    helper.start()
    work(cap, slice_done)
    helper.join()
    if failed:
        raise failed[0]
    return not stopped[0]
