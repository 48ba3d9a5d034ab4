"""The errors sg_bench raises on purpose: each message names the bad value and says how to fix it.

`sg-bench` turns these (and `sg_bench.data.store.StoreError`) into a one-line message and a non-zero exit; any
other exception is a bug and keeps its traceback. Each class also derives from the builtin a caller would
expect (`ValueError`, `TypeError`, `FileNotFoundError`), so ``except ValueError`` keeps working.
"""

from __future__ import annotations


class SgBenchError(Exception):
    """Base of every error sg_bench raises on purpose (bad input, a missing or damaged file)."""


class ConfigError(SgBenchError, ValueError):
    """A bad argument or env kwarg value (the message lists the allowed values)."""


class UnknownKwargError(ConfigError, TypeError):
    """A kwarg the env does not take (the message lists the ones it does)."""


class UnknownEnvError(ConfigError):
    """An env id that is not registered (the message suggests close matches)."""


class MissingFileError(SgBenchError, FileNotFoundError):
    """A file sg_bench needs does not exist (the message says how to make it)."""


class CorruptFileError(ConfigError):
    """A file exists but cannot be used (unreadable, or its content does not match what the code expects)."""
