"""The library's own errors. The command-line tools map them to exit codes (advjax.run.cli.exit_status): InputError
to 2, DataError (like any ValueError or FloatingPointError) to 1, each reported as one line `error: ...`.
"""


class AdvjaxError(Exception):
    """Every error advjax raises on purpose."""


class InputError(AdvjaxError):
    """Bad input: an option, a path or a pairing of policies that does not fit what was asked. The message says
    what is wrong and what to do instead."""


class DataError(AdvjaxError, ValueError):
    """Data that cannot be used: a corrupt or foreign file, a checkpoint of another config, NaN in training."""
