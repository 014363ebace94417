"""``python -m benchmarks.route [task] [method]``: which package files one outer iteration runs.

Runs ``rombrl-lite run --task TASK --method METHOD --profile smoke --stop-at 1`` into a
temporary folder under a profiler and prints, for each phase (before the first ``iterate()``,
inside it, after it), the package files one of whose functions runs. Every module of the package
is imported before the profiler starts, so what runs at import time (class bodies, module-level
tables) does not count: what is left is the route a reader follows, helpers included. Not a
speed benchmark; it measures how many files one iteration's code crosses (defaults: hopper,
bnn_lstm)."""

from __future__ import annotations

import collections
import importlib
import pkgutil
import sys
import tempfile
from pathlib import Path

import rombrl_lite
from rombrl_lite import algorithms, cli

ROOT = Path(rombrl_lite.__file__).parent
_NEW_LOCALS = 0x2  # co_flags of a function's frame (a class body has none)


def route(task: str = "hopper", method: str = "bnn_lstm") -> dict[str, set[str]]:
    """{phase: package files (relative to the package) whose functions ran in it}."""
    for info in pkgutil.walk_packages(rombrl_lite.__path__, "rombrl_lite."):
        if not info.name.endswith("__main__"):
            importlib.import_module(info.name)
    phase, seen = ["before"], collections.defaultdict(set)

    def profile(frame, event, arg):
        code = frame.f_code
        if event == "call" and code.co_flags & _NEW_LOCALS and code.co_filename.startswith(
                str(ROOT)):
            seen[phase[0]].add(str(Path(code.co_filename).relative_to(ROOT)))

    original = algorithms.ModelBased.iterate

    def iterate(self):
        phase[0] = "inside"
        try:
            return original(self)
        finally:
            phase[0] = "after"

    algorithms.ModelBased.iterate = iterate
    with tempfile.TemporaryDirectory() as out:
        sys.setprofile(profile)
        try:
            cli.main(["run", "--task", task, "--method", method, "--profile", "smoke",
                      "--stop-at", "1", "--results-dir", out, "--no-progress"])
        except SystemExit:
            pass
        finally:
            sys.setprofile(None)
            algorithms.ModelBased.iterate = original
    return dict(seen)


def main() -> None:
    task, method = (sys.argv[1:] + ["hopper", "bnn_lstm"][len(sys.argv[1:]):])[:2]
    seen = route(task, method)
    for phase in ("before", "inside", "after"):
        files = sorted(seen.get(phase, ()))
        print(f"{phase} the first iterate(): {len(files)} files: {' '.join(files)}")
    every = sorted(set().union(*seen.values()))
    print(f"in all: {len(every)} files")


if __name__ == "__main__":
    main()
