"""Build: the per-cycle modules (wingguard/_compiled.py lists them) compiled to C extensions with mypyc.

The same source and the same IEEE operations, so the same results; only faster. Without a working C
compiler, or with WINGGUARD_PURE=1 in the environment, the install is pure Python (a warning says so).
"""

import json
import os
import runpy
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_ext import build_ext

COMPILED = runpy.run_path(os.path.join("src", "wingguard", "_compiled.py"))
MODULES = COMPILED["MODULES"]


class OptionalBuildExt(build_ext):
    """A failed build leaves the whole install pure Python instead of failing it.

    All or nothing: the compiled modules call each other natively through one shared library, so one
    module left as source beside compiled ones would be a second copy of its classes.
    """

    def finalize_options(self):
        super().finalize_options()
        if self.parallel is None:  # the C of each module compiles apart (multi_file): use every core
            self.parallel = os.cpu_count() or 1

    def run(self):
        try:
            super().run()
        except Exception as exc:  # no compiler, no Python headers: the .py files are installed anyway
            for ext in self.extensions:  # what was built before the failure goes too
                path = self.get_ext_fullpath(ext.name)
                if os.path.exists(path):
                    os.remove(path)
            print(f"wingguard: compiling the per-cycle modules failed ({exc}); installing pure Python "
                  "(the same results, slower)", file=sys.stderr)
            return
        self._record_sources()

    def _record_sources(self):
        """Beside the extensions, the digest of each source they were built from (wingguard._compiled.stale)."""
        if not self.extensions:
            return
        first = MODULES[0]
        pkg = os.path.dirname(self.get_ext_fullpath(first))
        for _ in range(first.count(".") - 1):
            pkg = os.path.dirname(pkg)
        digests = {m: COMPILED["source_digest"](Path("src", *m.split(".")).with_suffix(".py")) for m in MODULES}
        with open(os.path.join(pkg, COMPILED["SOURCES_FILE"]), "w") as fh:
            json.dump(digests, fh, indent=1, sort_keys=True)

    def build_extension(self, ext):
        try:
            super().build_extension(ext)
        except Exception as exc:
            print(f"wingguard: compiling {ext.name} failed ({exc}); it stays pure Python", file=sys.stderr)


def extensions():
    if os.environ.get("WINGGUARD_PURE"):
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        print("wingguard: mypyc not available; installing pure Python", file=sys.stderr)
        return []
    paths = [os.path.join("src", *m.split(".")) + ".py" for m in MODULES]
    exts = mypycify(["--ignore-missing-imports", "--follow-imports=silent", *paths], opt_level="3", multi_file=True,
                     target_dir=os.path.join("build", "mypyc"))
    # no fused multiply-add (gcc contracts a * b + c on aarch64 by default) and no sin + cos merged into one
    # sincos call: the same roundings and the same libm calls as CPython's float operations and math module
    flags = ["-ffp-contract=off", "-fno-builtin-sin", "-fno-builtin-cos", "-fno-builtin-sincos"]
    for ext in exts:
        ext.extra_compile_args = [*ext.extra_compile_args, *flags]
    return exts


setup(ext_modules=extensions(), cmdclass={"build_ext": OptionalBuildExt})
