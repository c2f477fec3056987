"""Ctrl-C and SIGTERM as a *request to stop*, never as an exception in the middle of a write.

Python's default SIGINT handler raises ``KeyboardInterrupt`` wherever the main thread happens
to be: inside ``RecordingWriter.write_revolution`` half-way through a chunk, inside the
close that writes the summary and footer, inside a step-log line. The commands that write
files install :func:`stop_on_signals` instead: the first SIGINT or SIGTERM calls the
command's ``stop(reason)`` (which ends its socket loop) or marks a flag its loop tests, the command
finishes the unit of work in hand, closes its files and exits with its "interrupted" status.
Later signals while it closes are reported on stderr and otherwise ignored (they used to
break the close itself); SIGQUIT (Ctrl-\\) or SIGKILL still end the process at once.

Only the main thread can install handlers; elsewhere (a command run from a worker thread, as
some tests do) this does nothing and the caller's own handling applies.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator

_NAMES = {signal.SIGINT: "interrupted", signal.SIGTERM: "SIGTERM"}


@contextlib.contextmanager
def stop_on_signals(stop: Callable[[str], None] | None = None, *,
                    command: str) -> Iterator[list[str]]:
    """Within the block, the first SIGINT/SIGTERM calls ``stop(reason)`` (reason
    ``"interrupted"`` or ``"SIGTERM"``) on a new thread; yields the list of the reasons
    received so far (empty if none: a loop can test it between units of work). The previous
    handlers are restored on exit."""
    received: list[str] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def handler(signum: int, _frame: object) -> None:
        reason = _NAMES.get(signum, f"signal {signum}")
        received.append(reason)
        if len(received) == 1:
            if stop is not None:
                # From a thread of its own: the handler runs in the main thread between two
                # bytecodes, possibly while that thread holds a lock `stop` needs (an Event's).
                threading.Thread(target=stop, args=(reason,), daemon=True,
                                 name=f"{command} stop").start()
        else:
            print(f"{command}: already stopping ({reason} ignored); closing the output files",
                  file=sys.stderr, flush=True)

    previous = {s: signal.signal(s, handler) for s in _NAMES}
    try:
        yield received
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
