"""JAX's persistent compilation cache for the command-line tools (train.py, evaluate.py).

On by default: compiled programs are written to `cache_dir()` and a later run with the same programs loads
them instead of compiling again. The directory is JAX_COMPILATION_CACHE_DIR where set, else
$XDG_CACHE_HOME/advjax/jax, else ~/.cache/advjax/jax.
"""

from __future__ import annotations

import os
import threading

NO_CACHE_HELP = ("do not use JAX's persistent compilation cache (default: on, in $JAX_COMPILATION_CACHE_DIR, "
                 "else $XDG_CACHE_HOME/advjax/jax or ~/.cache/advjax/jax)")
MIN_COMPILE_SECONDS = 0.5  # programs that compile faster than this are not worth a cache entry


def cache_dir(environ=None) -> str:
    """Where compiled programs are kept (see the module docstring)."""
    environ = os.environ if environ is None else environ
    if environ.get("JAX_COMPILATION_CACHE_DIR"):
        return environ["JAX_COMPILATION_CACHE_DIR"]
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "advjax", "jax")


def configure(enabled: bool = True, directory: str | None = None) -> str | None:
    """Turns the cache on in `directory` (default cache_dir()) and returns it, or turns it off (None; also
    where the directory cannot be created). Call before the first compilation."""
    import jax

    directory = directory or cache_dir()
    try:
        if enabled:
            os.makedirs(directory, exist_ok=True)
    except OSError:
        enabled = False
    if not enabled:
        jax.config.update("jax_enable_compilation_cache", False)
        return None
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", directory)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return directory


def describe() -> str:
    """Where this process's compiled programs come from, in words: JAX's persistent cache (its directory and
    how many programs it holds) or compiling every program."""
    import jax

    if not jax.config.jax_enable_compilation_cache or not jax.config.jax_compilation_cache_dir:
        return "no compilation cache: every program compiles"  # --no-compile-cache
    directory = jax.config.jax_compilation_cache_dir
    try:
        names = [n for n in os.listdir(directory) if not n.startswith(".")]
    except OSError:
        names = []
    entries = [n for n in names if n.endswith("-cache")]  # JAX writes <key>-cache and <key>-atime per program
    held = len(entries) if entries else len(names)
    if not held:
        return f"JAX's compilation cache in {directory} is empty: every program compiles, kept for the next run"
    return (f"JAX's compilation cache in {directory} holds {held} programs: those this run needs load instead of "
            f"compiling")


# ---- what each compile cost and where it came from -------------------------------------------------------------
# JAX reports every step of a compile through jax.monitoring, on the thread that compiles: tracing to a jaxpr,
# lowering to MLIR, the backend's compile (or the persistent cache's load), and whether the persistent cache held
# the program. A Tally counts those of one thread while it is open, so the programs compiled beside the warm-up
# (advjax.run.compiling) each get their own figures.
_TRACE = "/jax/core/compile/jaxpr_trace_duration"
_LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
_BACKEND = "/jax/core/compile/backend_compile_duration"
_REQUESTS = "/jax/compilation_cache/compile_requests_use_cache"
_HITS = "/jax/compilation_cache/cache_hits"
_WRITES = "/jax/compilation_cache/cache_misses"  # JAX records a "miss" when it writes the compiled program
_SAVED = "/jax/compilation_cache/compile_time_saved_sec"
_OPEN: dict = {}  # thread id -> the Tallies open on it
_LISTENING = []


class Tally(dict):
    """One thread's compile figures while open: `trace_s`, `lower_s`, `xla_s` (the backend's compile or the cache's
    load), `programs` (that asked the persistent cache), `cache_hits`, `cache_writes` and `saved_s` (the compile
    time the hits saved, as the cache recorded it)."""

    FIELDS = ("trace_s", "lower_s", "xla_s", "programs", "cache_hits", "cache_writes", "saved_s")

    def __init__(self):
        super().__init__({k: 0 for k in self.FIELDS})
        self.thread = threading.get_ident()

    def __enter__(self):
        _listen()
        _OPEN.setdefault(self.thread, []).append(self)
        return self

    def __exit__(self, *exc):
        _OPEN[self.thread].remove(self)
        return False

    def record(self, seconds: float) -> dict:
        """The figures with the program's whole compile time, as summary.json keeps them."""
        return {"seconds": seconds, **self}

    def describe(self) -> str:
        """The figures in words: "tracing 3.1 s, lowering 0.8 s, XLA 8.4 s; 1 of 1 programs from the persistent
        cache"."""
        parts = f"tracing {self['trace_s']:.1f} s, lowering {self['lower_s']:.1f} s, XLA {self['xla_s']:.1f} s"
        if not _cache_on():
            return f"{parts}; no persistent cache"
        n, hits = self["programs"], self["cache_hits"]
        if not n:
            return f"{parts}; no program asked the persistent cache"
        saved = f", saving {self['saved_s']:.1f} s" if hits else ""
        wrote = f"; {self['cache_writes']} written to it" if self["cache_writes"] else ""
        return f"{parts}; {hits} of {n} programs from the persistent cache{saved}{wrote}"


def _cache_on() -> bool:
    import jax

    return bool(jax.config.jax_enable_compilation_cache and jax.config.jax_compilation_cache_dir)


def _add(field: str, value) -> None:
    for t in _OPEN.get(threading.get_ident(), ()):
        t[field] += value


def _on_event(event: str, **_) -> None:
    field = {_REQUESTS: "programs", _HITS: "cache_hits", _WRITES: "cache_writes"}.get(event)
    if field:
        _add(field, 1)


def _on_duration(event: str, seconds: float, **_) -> None:
    field = {_TRACE: "trace_s", _LOWER: "lower_s", _BACKEND: "xla_s", _SAVED: "saved_s"}.get(event)
    if field:
        _add(field, seconds)


def _listen() -> None:
    """Registers the listeners once per process."""
    if not _LISTENING:
        import jax

        jax.monitoring.register_event_listener(_on_event)
        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        _LISTENING.append(True)


# ---- Warp's kernel cache --------------------------------------------------------------------------------------
def warp_kernel_modules() -> tuple[str, int] | None:
    """(Warp's kernel cache directory, how many compiled modules it holds), or None where Warp is not loaded.
    Under MJX's Warp backend the physics' CUDA kernels are built on their first launch (the warm-up's first
    step) and kept there; a later run loads them instead."""
    import sys

    warp = sys.modules.get("warp")
    if warp is None:
        return None
    directory = warp.config.kernel_cache_dir
    if not directory:
        return None
    try:
        held = sum(1 for n in os.listdir(directory) if n.startswith("wp_"))
    except OSError:
        held = 0
    return directory, held


def describe_warp_cache(before: tuple[str, int] | None, after: tuple[str, int] | None) -> str | None:
    """One line on what the warm-up did to Warp's kernel cache (None where Warp is not loaded)."""
    if after is None:
        return None
    directory, held = after
    built = held - (before[1] if before else 0)
    if built > 0:
        return (f"Warp kernels: {built} modules built and kept in {directory} ({held} held); a later run loads "
                f"them")
    return f"Warp kernels: loaded from {directory} ({held} modules held, none built)"
