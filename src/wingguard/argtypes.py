"""Argument types shared by the CLI's commands: each refusal is one line naming the flag."""

from __future__ import annotations

import argparse
import math

__all__ = ["check_duration", "finite_float", "positive_float", "nonneg_float", "int_range", "SEED", "RUNS", "WORKERS"]


def finite_float(text: str) -> float:
    """A finite float (no nan, no inf)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def positive_float(text: str) -> float:
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a number above 0, got {text!r}")
    return v


def int_range(lo: int, hi: int):
    """An integer type in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            v = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text[:40]!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer in {lo}..{hi}, got {text[:40]}")
        return v

    parse.__name__ = "integer"
    return parse


SEED = int_range(0, 2**63 - 1)  # the HIL hello carries the seed as int64


def scheduler_address(text: str) -> str:
    """A Dask scheduler's address: [tcp:// | tls://]HOST:PORT, the port in 1..65535."""
    rest = text
    for scheme in ("tcp://", "tls://"):
        if text.startswith(scheme):
            rest = text[len(scheme):]
            break
    host, sep, port = rest.rpartition(":")
    if not (sep and host and "/" not in host and port.isdigit() and 1 <= int(port) <= 65535):
        raise argparse.ArgumentTypeError(f"expected tcp://HOST:PORT (a Dask scheduler), got {text[:60]!r}")
    return text


def branch_point(text: str) -> tuple[int, int]:
    """``CYCLE:SEED`` of ``wingguard run --branch``: both integers >= 0."""
    cycle, sep, seed = text.partition(":")
    try:
        c, b = int(cycle, 10), int(seed, 10)
    except ValueError:
        c = b = -1
    if not sep or c < 0 or not 0 <= b <= 2**63 - 1:
        raise argparse.ArgumentTypeError(f"expected CYCLE:SEED, two integers >= 0, got {text[:40]!r}")
    return c, b


branch_point.__name__ = "branch point"
RUNS = int_range(1, 100_000)
WORKERS = int_range(1, 256)


def nonneg_float(text: str) -> float:
    v = finite_float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def refuse_chain(scn, wingmen: int | None, why: str) -> None:
    """Refuse a chain (``--wingmen`` N > 1, or a scenario with formation.wingmen > 1) for a one-wingman backend.

    ``why`` says what the command reaches (e.g. "hil reaches one firmware over one link"); the message names
    the flag or the scenario key the chain came from.
    """
    if wingmen in (None, 1) and scn.formation.wingmen == 1:
        return
    from .errors import UsageError

    what = (f"--wingmen {wingmen}" if wingmen is not None else
            f"scenario '{scn.name}': formation.wingmen = {scn.formation.wingmen}")
    raise UsageError(f"{what}: {why}; a chain of wingmen runs in process only ('wingguard run --wingmen N')")


def check_duration(scn, duration: float | None, what: str = "--duration") -> None:
    """Refuse a duration override the scenario's own limits reject (period, cycle count), in one line."""
    if duration is None:
        return
    from .config import ScenarioError
    from .errors import UsageError

    try:
        scn.with_overrides(duration=duration)
    except ScenarioError as exc:
        raise UsageError(f"{what} {duration:g}: {str(exc).split(': ', 1)[1]}") from None
