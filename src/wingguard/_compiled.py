"""The per-cycle modules that the install compiles with mypyc, and how to run without them.

``pip install`` compiles the modules below to C extensions (setup.py): the same
Python source, typed; the same IEEE double operations in the same order and the
same libm ``sin``/``cos``/``exp`` that CPython's ``math`` calls, built with
``-ffp-contract=off`` (no fused multiply-add), so a compiled run writes the same
bytes as a pure-Python one (tests/test_compiled.py runs both and compares; the
golden files hold both to the same summaries). An install without a C compiler,
or with ``WINGGUARD_PURE=1`` set at install time, is pure Python.

At run time ``WINGGUARD_PURE=1`` makes ``import wingguard`` load these modules
from their ``.py`` source even where the extensions are built: the escape hatch
when an editable checkout's extensions are older than its source (edit a listed
module, and until ``pip install -e .`` runs again the extension, not the edit,
is what runs: :func:`stale` names them and ``wingguard`` warns on stderr).

This module imports only the standard library: setup.py reads :data:`MODULES`
from it before anything is installed.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
from pathlib import Path

__all__ = ["MODULES", "PURE_ENV", "SOURCES_FILE", "compiled", "source_digest", "stale", "use_pure_source"]

PURE_ENV = "WINGGUARD_PURE"
#: Written by the build beside this file: the SHA-256 of each listed module's source the extensions were built from.
SOURCES_FILE = "_compiled_sources.json"

#: Everything a cycle runs: the plant, the firmware and its estimator and guard, the radio, the loop.
MODULES = (
    "wingguard.plant.robot",
    "wingguard.plant.leader",
    "wingguard.plant.motor",
    "wingguard.plant.ultrasonic",
    "wingguard.sim.world",
    "wingguard.sim.loop",
    "wingguard.firmware.wingman",
    "wingguard.firmware.aids",
    "wingguard.estimation.kf",
    "wingguard.estimation.akf",
    "wingguard.guard.logic",
    "wingguard.control.autopilot",
    "wingguard.control.mixing",
    "wingguard.control.motor_map",
    "wingguard.radio.channel",
    "wingguard.radio.link",
    "wingguard.radio.xbee",
    "wingguard.radio.payload",
    "wingguard.types",
)

_PKG = Path(__file__).resolve().parent


def _source(name: str) -> Path:
    return _PKG.joinpath(*name.split(".")[1:]).with_suffix(".py")


def _extension(name: str) -> Path | None:
    src = _source(name)
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        ext = src.with_name(src.stem + suffix)
        if ext.exists():
            return ext
    return None


def source_digest(path: Path) -> str:
    """SHA-256 of a source file, as the build records it in :data:`SOURCES_FILE`."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def compiled() -> list[str]:
    """The listed modules whose imported form is a compiled extension."""
    out = []
    for name in MODULES:
        mod = sys.modules.get(name)
        origin = getattr(mod, "__file__", None) if mod is not None else None
        if origin is None:
            spec = importlib.util.find_spec(name)
            origin = spec.origin if spec is not None else None
        if origin is not None and not origin.endswith(".py"):
            out.append(name)
    return out


def stale() -> list[str]:
    """Listed modules whose built extension was compiled from another source than the ``.py`` beside it (an
    editable checkout edited since ``pip install -e .``), unless the source is what runs (``WINGGUARD_PURE=1``).

    Compared by content (:data:`SOURCES_FILE`), not by time: a rebuild whose C did not change keeps the
    extension's old time stamp, and a checkout or a copy moves the times of both."""
    if os.environ.get(PURE_ENV):
        return []
    try:
        built = json.loads((_PKG / SOURCES_FILE).read_text())
    except (OSError, ValueError):  # no record (a pure install, or built before there was one): nothing to compare
        return []
    return [name for name in MODULES
            if _extension(name) is not None and built.get(name) != source_digest(_source(name))]


class _SourceFinder(importlib.abc.MetaPathFinder):
    """Finds the listed modules as their ``.py`` source, ahead of the extensions beside them."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname not in MODULES:
            return None
        src = _source(fullname)
        loader = importlib.machinery.SourceFileLoader(fullname, str(src))
        return importlib.util.spec_from_file_location(fullname, src, loader=loader)


def use_pure_source() -> None:
    """Load the listed modules from source from now on (called by ``import wingguard`` under ``WINGGUARD_PURE``)."""
    if not any(isinstance(f, _SourceFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _SourceFinder())
