"""Command-line flags built from a dataclass's fields: one flag per field, its help the field's source comment.

    from advjax.run import cli
    from advjax.config import TrainConfig

    p = argparse.ArgumentParser()
    cli.add_flags(p, TrainConfig, skip=("protagonist", "adversary"))   # --num-envs, --target-alpha, ...
    args = p.parse_args(argv)
    fields = cli.given(args, TrainConfig, skip=("protagonist", "adversary"))  # only the flags given
    cfg = dataclasses.replace(preset, **fields)

`add_flags(parser, cls, *, prefix="", defaults=None, skip=(), names=None, types=None, choices=None,
metavars=None, notes=None, template=HELP)` adds `--<prefix><field-name>` (underscores as dashes, dest
`<prefix_><field>`) for every field of `cls` not in `skip` and returns {field: dest}. Every flag defaults to
None, "not given" (the caller's preset or the dataclass's own default then applies); `given(args, cls, ...)`
(same prefix and skip) returns {field: value} of the flags that were given, so an optional field can be set to
None explicitly ("--grad-clip none"). Field types: int, float, str, bool (`--x/--no-x`), `X | None` of those
("none" gives None) and tuple[int, ...] ("64,64"); `types` replaces a field's parser (a callable of the
string). The help is the field's comment (`field_comments`) plus notes[field], then "(default: D)" with D
from `defaults` (an instance, default `cls()` where it can be built; else the field's own default); `names`
renames a flag (field -> flag name without "--"); `choices` and `metavars` go to argparse (the metavar
otherwise says the type: N, X, N,N, NAME, with "|none" where None is allowed); `template` formats the help
from comment, default and field.

`field_comments(cls)` reads the comments from the class's source: a field's trailing `# ...` comment, after
the `#` comment lines directly above it; a field with neither shares the comment lines above the group of
fields it directly follows.

`UsageError` (advjax.errors.InputError): bad input, reported as one line `error: ...` with exit status 2; `check_amplitudes(values,
flag)` raises one for a disturbance amplitude out of range, `check_writable_dir(path, flag)` for a directory that
cannot be made. `Parser`: an ArgumentParser whose own errors (a missing argument, a value its type refuses) are
one line with exit status 2 as well, not the usage block. `comma_items(text)`: the items of a comma-separated
list, refusing an empty one ("0.2,,0.4").
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import io
import os
import sys
import tempfile
import textwrap
import tokenize
import types as pytypes
import typing
from typing import Any, Callable

from advjax.errors import InputError
from advjax.types import alpha_problem

HELP = "{comment} (default: {default})"  # the help of a flag: the field's comment and its default
_GIVEN = "_given_flags"  # the Namespace attribute that records which dests were given on the command line


# Bad input, reported as one line with exit status 2: the library's InputError, which the tools raise too.
UsageError = InputError


class Parser(argparse.ArgumentParser):
    """argparse's parser with its errors as one line (`error: ... (see PROG --help)`), exit status 2."""

    def error(self, message):
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def comma_items(text: str) -> list[str]:
    """The stripped items of the comma-separated `text` ([] where it has none: "", ","); a ValueError for an
    empty item among others ("0.2,,0.4")."""
    items = [x.strip() for x in str(text).split(",")]
    if not any(items):
        return []
    if "" in items:
        raise ValueError(f"empty item in {text!r}")
    return items


def check_writable_dir(path: str, flag: str) -> None:
    """A UsageError naming `flag` unless `path` is a directory or can be made one (its nearest existing
    ancestor is a writable directory)."""
    if os.path.exists(path) and not os.path.isdir(path):
        raise UsageError(f"{flag} {path} is a file, not a directory; pick another {flag}")
    parent = os.path.abspath(path)
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent) or not os.access(parent, os.W_OK):
        raise UsageError(f"cannot create {path}: {parent} is not a writable directory; pick another {flag}")
    try:  # permissions can say yes where the file system says no (/proc, a read-only mount, root's access())
        os.rmdir(tempfile.mkdtemp(prefix=".advjax-check-", dir=parent))
    except OSError as e:
        raise UsageError(f"cannot create {path}: {parent} does not take new folders ({e.strerror}); "
                         f"pick another {flag}") from None


def check_amplitudes(values, flag: str) -> None:
    """A UsageError naming `flag` for the first of `values` outside [0, advjax.types.MAX_ALPHA]."""
    for value in values:
        if (problem := alpha_problem(value, flag)) is not None:
            raise UsageError(problem)


def exit_status(body: Callable[[], Any], interrupted: str | Callable[[], str] = "interrupted") -> int:
    """Runs a command-line tool's `body()` and returns its exit status: 0; 2 with a one-line `error: ...` for a
    InputError (bad input; UsageError); 1 for a DataError, ValueError or FloatingPointError (a corrupt file, NaN in
    training) or an
    OSError (a file that cannot be read or written: one line, not a traceback); 130
    with the line `interrupted` (or what `interrupted()` returns then) on Ctrl-C."""
    try:
        body()
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (ValueError, FloatingPointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        where = f" {e.filename}" if e.filename else ""
        print(f"error: cannot read or write{where}: {e.strerror or e}; check the path, its permissions and the "
              "free space", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(interrupted() if callable(interrupted) else interrupted, file=sys.stderr)
        return 130
    return 0


def process_age() -> float:
    """Seconds since this process started (its imports included), from Linux's /proc; 0 where unreadable."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])  # field 22: start time after boot
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(0.0, uptime - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return 0.0


def exit_now(rc: int, busy: Callable[[], bool]) -> int:
    """`rc`; but where `busy()` says interpreter shutdown would go wrong (a native thread such as a background
    XLA compile still running, which aborts it with exit 134 instead of rc; or a damaged checkpoint's
    abandoned reads, which print a traceback each), the process ends here with os._exit(rc) after flushing
    stdout and stderr. Call it last, once every file is closed."""
    if busy():
        sys.stdout.flush()
        sys.stderr.flush()
        from advjax.run import stderr_filter  # light: what it forwards must reach the terminal before the exit

        stderr_filter.restore()
        os._exit(rc)
    return rc


@functools.cache
def field_comments(cls) -> dict[str, str]:
    """{field: its comment} from the source of dataclass `cls` (see the module docstring); fields without one
    are left out."""
    source = textwrap.dedent(inspect.getsource(cls))
    comments, above, trailing, line, group = {}, [], None, [], None
    depth = 0
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.INDENT:
            depth += 1
        elif tok.type == tokenize.DEDENT:
            depth -= 1
        elif tok.type == tokenize.COMMENT:
            text = tok.string.lstrip("#").strip()
            if line:
                trailing = text
            else:
                above.append(text)
        elif tok.type == tokenize.NL and not line:
            if not above or tok.line.strip() == "":  # a blank line ends any comment block and field group
                above, group = [], None
        elif tok.type == tokenize.NEWLINE:
            name = _field_name(line) if depth == 1 else None
            if name is None:
                group = None
            else:
                if above:  # starts a group of fields that share these lines
                    group = lead = above
                elif trailing is None:
                    lead = group or []
                else:  # its own comment only: the end of any group
                    group, lead = None, []
                text = " ".join(lead + ([trailing] if trailing else []))
                if text:
                    comments[name] = text
            above, trailing, line = [], None, []
        elif tok.type not in (tokenize.ENCODING, tokenize.ENDMARKER):
            line.append(tok)
    return comments


def _field_name(line: list) -> str | None:
    """The field a logical line of a class body declares (`name: type ...`), or None."""
    if len(line) >= 2 and line[0].type == tokenize.NAME and line[1].string == ":":
        return line[0].string
    return None


def parse_int_tuple(text: str) -> tuple[int, ...]:
    """Parses "64,64" as (64, 64); a ValueError for an empty list or item."""
    values = tuple(int(x) for x in comma_items(text))
    if not values:
        raise ValueError("empty list")
    return values


parse_int_tuple.__name__ = "comma-separated int"


def optional(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """`parse`, or None for "none"."""

    def parse_optional(text: str):
        return None if text.strip().lower() == "none" else parse(text)

    parse_optional.__name__ = f"{getattr(parse, '__name__', 'value')} or none"
    return parse_optional


def _parser_of(hint) -> tuple[Callable[[str], Any] | None, bool]:
    """(parser of the string, whether it is a bool flag) for a resolved type hint."""
    if hint is bool:
        return None, True
    if hint in (int, float, str):
        return hint, False
    if typing.get_origin(hint) is tuple and typing.get_args(hint) == (int, ...):
        return parse_int_tuple, False
    if typing.get_origin(hint) in (typing.Union, pytypes.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(hint)) == 2:
            parse, _ = _parser_of(args[0])
            if parse is not None:
                return optional(parse), False
    raise TypeError(f"no command-line parser for type {hint!r}; pass types={{field: parser}} or skip it")


def _metavar(hint, name: str) -> str:
    """How a value of type `hint` is written: N (int), X (float), N,N (tuple of ints), NAME (str), with
    "|none" where None is allowed."""
    if typing.get_origin(hint) in (typing.Union, pytypes.UnionType):
        base = [a for a in typing.get_args(hint) if a is not type(None)][0]
        return _metavar(base, name) + "|none"
    if typing.get_origin(hint) is tuple:
        return "N,N"
    return {int: "N", float: "X"}.get(hint, name.upper())


def default_text(value) -> str:
    """A default as it is written on the command line."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value)
    return str(value)


def _defaults(cls, defaults):
    if defaults is not None:
        return lambda f: getattr(defaults, f.name)
    try:
        instance = cls()
        return lambda f: getattr(instance, f.name)
    except TypeError:  # required fields: each field's own default, where it has one
        return lambda f: (f.default if f.default is not dataclasses.MISSING else
                          f.default_factory() if f.default_factory is not dataclasses.MISSING else dataclasses.MISSING)


class _Store(argparse.Action):
    """Stores the value and records that the flag was given."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        _mark(namespace, self.dest)


class _StoreBool(argparse.BooleanOptionalAction):
    def __call__(self, parser, namespace, values, option_string=None):
        super().__call__(parser, namespace, values, option_string)
        _mark(namespace, self.dest)


def _mark(namespace, dest: str) -> None:
    if not hasattr(namespace, _GIVEN):
        setattr(namespace, _GIVEN, set())
    getattr(namespace, _GIVEN).add(dest)


def _fields(cls, skip):
    return [f for f in dataclasses.fields(cls) if f.name not in skip]


def _dest(prefix: str, name: str) -> str:
    return prefix.replace("-", "_") + name


def add_flags(parser, cls, *, prefix: str = "", defaults=None, skip=(), names: dict | None = None,
              types: dict | None = None, choices: dict | None = None, metavars: dict | None = None,
              notes: dict | None = None, template: str = HELP) -> dict[str, str]:
    """A flag for every field of dataclass `cls` not in `skip` (see the module docstring); {field: dest}."""
    names, types, choices, metavars, notes = (d or {} for d in (names, types, choices, metavars, notes))
    hints = typing.get_type_hints(cls)
    comments = field_comments(cls)
    default_of = _defaults(cls, defaults)
    dests = {}
    for f in _fields(cls, skip):
        dest = _dest(prefix, f.name)
        flag = "--" + names.get(f.name, prefix + f.name.replace("_", "-"))
        comment = " ".join(x for x in (comments.get(f.name, ""), notes.get(f.name, "")) if x)
        default = default_of(f)
        if default is dataclasses.MISSING:
            help_text = comment
        else:
            help_text = template.format(comment=comment, default=default_text(default),
                                        field=f.name.replace("_", "-")).strip()
        kw = dict(dest=dest, default=None, help=help_text.replace("%", "%%"))
        if f.name in choices:
            kw["choices"] = choices[f.name]
        if f.name in metavars:
            kw["metavar"] = metavars[f.name]
        elif f.name not in choices and hints[f.name] is not bool:
            kw["metavar"] = _metavar(hints[f.name], f.name)
        if f.name in types:
            parser.add_argument(flag, type=types[f.name], action=_Store, **kw)
        else:
            parse, is_bool = _parser_of(hints[f.name])
            if is_bool:
                parser.add_argument(flag, action=_StoreBool, **kw)
            else:
                parser.add_argument(flag, type=parse, action=_Store, **kw)
        dests[f.name] = dest
    return dests


def given(args: argparse.Namespace, cls, *, prefix: str = "", skip=()) -> dict[str, Any]:
    """{field: value} of the flags of add_flags(..., cls, prefix=prefix, skip=skip) given in `args`."""
    marked = getattr(args, _GIVEN, set())
    out = {}
    for f in _fields(cls, skip):
        dest = _dest(prefix, f.name)
        if dest in marked:
            out[f.name] = getattr(args, dest)
    return out


def was_given(args: argparse.Namespace, dest: str) -> bool:
    """Whether the flag storing `dest` (added by add_flags) was given."""
    return dest in getattr(args, _GIVEN, set())
