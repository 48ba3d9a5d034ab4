"""What every group of `sg-bench` verbs shares: env-id argument types, output-file checks, the canonical command
line recorded in result rows."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from sg_bench.envs import resolve_env_id
from sg_bench.errors import UnknownEnvError

DEFAULT_ENV = "sg_bench/PineappleBowl-v0"
VIDEO_SUFFIXES = (".mp4", ".gif")


def env_id(text: str) -> str:
    """argparse type: a registered env id, the ``sg_bench/`` prefix optional (`resolve_env_id`)."""
    try:
        return resolve_env_id(text)
    except UnknownEnvError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def env_id_or_all(text: str) -> str:
    return text if text == "all" else env_id(text)



def output_file(*suffixes: str):
    """argparse type: a file path whose suffix is one of `suffixes` (``.mp4``, ``.gif``, ``.png``...)."""

    def check(text: str) -> str:
        if Path(text).suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(f"{text!r}: write one of {', '.join(suffixes)} (the format follows the "
                                             "suffix)")
        return text

    return check


def command_line(verb: str, args: argparse.Namespace, keys: list[str]) -> str:
    """``sg-bench VERB --key value ...`` for the parsed `keys` of `args`, in one canonical form (rows record it)."""
    parts = ["sg-bench", verb]
    for key in keys:
        value = getattr(args, key)
        flag = "--" + key.replace("_", "-")
        if value is None or value is False or value == []:
            continue
        if value is True:
            parts.append(flag)
        elif isinstance(value, list):
            for v in value:
                parts += [flag, str(v)]
        else:
            parts += [flag, str(value)]
    return shlex.join(parts)


__all__ = ["DEFAULT_ENV", "VIDEO_SUFFIXES", "command_line", "env_id", "env_id_or_all", "output_file"]
