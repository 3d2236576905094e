"""The benchmarks of dcaljax, one program each: `python -m benchmarks.NAME --help`."""

import sys

if sys.argv[:1] == ["-m"]:  # `python -m benchmarks.NAME` is starting (runpy imports this first): until its main
    from dcaljax.cli.errors import quit_on_signal  # runs, a signal ends it quietly, with no traceback from an import

    quit_on_signal("python -m benchmarks")
