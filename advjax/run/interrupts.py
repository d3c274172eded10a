"""Ctrl-C as it comes, recorded, for train.py and evaluate.py; this module imports nothing heavy, so the tools
install it before JAX loads.

One that lands in a garbage-collector callback (JAX registers one while it loads) would be printed as
"Exception ignored" and otherwise lost, and the command would go on: the handler records it and returns there,
and `raise_pending` raises it at the tools' next check (after the imports, the set-up and every chunk).

A Ctrl-C that lands while a compiled extension initialises (MuJoCo's `_specs`, for one) comes back as that
import's ImportError, raised from the KeyboardInterrupt: `caused_by_interrupt` tells such an error from a real one.
"""

import signal

PENDING = []  # the signals that landed where a raise would have been lost, not raised yet


def _handler(signum, frame):
    while frame is not None:  # in such a callback a raise is dropped (with a traceback): raise_pending raises it
        if frame.f_code.co_name.endswith("gc_callback"):
            PENDING.append(signum)
            return
        frame = frame.f_back
    raise KeyboardInterrupt


def install() -> None:
    """The recorder as SIGINT's handler, where Python's own is the handler now (not where a caller set another,
    or ignores the signal)."""
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _handler)


def raise_pending() -> None:
    """KeyboardInterrupt if a Ctrl-C came and was not raised where it landed (once: it is then raised)."""
    if PENDING:
        PENDING.clear()
        raise KeyboardInterrupt


def caused_by_interrupt(error: BaseException) -> bool:
    """Whether `error` is a KeyboardInterrupt, or was raised from or while handling one (an extension module's
    "initialization failed" around a Ctrl-C)."""
    seen = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, KeyboardInterrupt):
            return True
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return False
