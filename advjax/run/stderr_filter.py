"""XLA's slow-compile alarm kept off a command-line tool's terminal.

When one compile runs past two minutes (the contact-rich MJX physics on a 2-core CPU with a cold cache can),
XLA's C++ logging writes a banner to file descriptor 2:

    E1223 20:11:11.123456  4242 slow_operation_alarm.cc:73]
    ********************************
    [Compiling module jit_train_chunk] Very slow compile? If you want to file a bug, run with envvar ...
    ********************************

It reads like a failure, though nothing is wrong: the compile is slow, and the run's log already says what
compiles and how long it took. No XLA flag turns it off, and TF_CPP_MIN_LOG_LEVEL=3 would hide every other
C++ error with it. So train.py and evaluate.py route their descriptor 2 through a small filter process that
forwards everything except such banners, each of which becomes one line saying what is still compiling.

The filter is a process of its own, not a thread: if the tool dies (a native crash, kill -9) the filter still
drains what the tool wrote before it died, so no error message is lost. It ignores SIGINT (Ctrl-C reaches
the tool, whose one-line message the filter then forwards) and ends when the last writer closes its end.
`restore()` (at exit, and in advjax.run.cli.exit_now before an os._exit) puts descriptor 2 back and waits for the
filter to drain. ADVJAX_RAW_STDERR=1 leaves stderr as it is.

This module imports nothing heavy: it runs before JAX loads.
"""

from __future__ import annotations

import atexit
import os
import subprocess
import sys

# The filter process: forwards its stdin to its stderr, dropping XLA's slow-operation banners (a log line of
# slow_operation_alarm.cc whose message opens with a line of stars and ends with the next one). A held
# banner that does not close within MAX_LINES lines or HOLD_S seconds is forwarded as it is.
FILTER = r"""
import os, re, select, signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
MAX_LINES, HOLD_S = 64, 2.0
out = sys.stderr.buffer
stars = re.compile(rb"^\*{8,}\s*$")
module = re.compile(rb"\[Compiling module ([^\]]+)\] Very slow compile\?")

def banner_end(lines, i):
    # index of the closing star line of a banner opening at lines[i]; -1 if not a banner; None if unknown yet
    if i + 1 >= len(lines):
        return None
    if not stars.match(lines[i + 1]):
        return -1
    for j in range(i + 2, min(len(lines), i + 2 + MAX_LINES)):
        if stars.match(lines[j]):
            return j
    return None if len(lines) < i + 2 + MAX_LINES else -1

def emit(lines, final, held_since):
    # writes what can be decided; returns (lines kept for later, when holding started)
    i = 0
    while i < len(lines):
        line = lines[i]
        if b"slow_operation_alarm.cc" in line:
            end = banner_end(lines, i)
            if end is None and not final and time.monotonic() - held_since < HOLD_S:
                return lines[i:], held_since
            if end is not None and end >= 0:
                text = b"".join(lines[i:end + 1])
                found = module.search(text)
                if found:
                    out.write(b"still compiling " + found.group(1) + b" (past XLA's two-minute alarm; JAX's "
                              b"compilation cache lets a later run skip it)\n")
                i = end + 1
                continue
        out.write(line)
        i += 1
    return [], time.monotonic()

pending, partial, held_since = [], b"", time.monotonic()
while True:
    ready, _, _ = select.select([0], [], [], 0.2)
    chunk = os.read(0, 65536) if ready else None
    if chunk == b"":
        break
    if chunk:
        parts = (partial + chunk).split(b"\n")
        partial = parts.pop()
        pending += [p + b"\n" for p in parts]
    elif partial and not pending:  # a line without its newline yet (a prompt): show it
        out.write(partial)
        partial = b""
    if not pending:
        held_since = time.monotonic()
    pending, held_since = emit(pending, False, held_since)
    out.flush()
emit(pending + ([partial] if partial else []), True, held_since)
out.flush()
"""

_state: dict = {}


def install() -> None:
    """Routes this process's descriptor 2 through the filter (once; not where ADVJAX_RAW_STDERR=1 or the
    filter cannot start, where stderr stays as it is)."""
    if _state or os.environ.get("ADVJAX_RAW_STDERR") == "1" or os.name != "posix":
        return
    try:
        sys.stderr.flush()
        saved = os.dup(2)
        read, write = os.pipe()
        proc = subprocess.Popen([sys.executable, "-S", "-c", FILTER], stdin=read, stdout=subprocess.DEVNULL,
                                stderr=saved, close_fds=True)
    except OSError:
        return
    os.close(read)
    os.dup2(write, 2)
    os.close(write)
    _state.update(saved=saved, proc=proc)
    atexit.register(restore)


def restore(timeout: float = 10.0) -> None:
    """Puts descriptor 2 back and waits (at most `timeout` s) for the filter to forward what it holds."""
    if not _state:
        return
    try:
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    os.dup2(_state["saved"], 2)  # closes this process's write end: the filter sees its end of input
    try:
        _state["proc"].wait(timeout)
    except subprocess.TimeoutExpired:  # a child process still holds the write end: it drains on its own
        pass
    os.close(_state.pop("saved"))
    _state.clear()
