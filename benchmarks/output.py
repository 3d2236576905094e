"""The command line every benchmark shares: its parser, the --json results file (checked
before the run, strict JSON, marked with the program that wrote it) and its exit codes.

    def main(argv=None):
        return output.run(PROG, _main, argv)        # cli.run_main: one-line errors, signals
    def _main(argv):
        p = output.parser(PROG, __doc__); ...; a = p.parse_args(argv)
        json_path = output.check_json(a, PROG)      # before any work: folder, overwrite, ownership
        ...; output.write_json(json_path, R, PROG)
"""

from __future__ import annotations

import argparse

from dcaljax import cli


def parser(prog: str, doc: str, json: bool = True) -> cli.Parser:
    """cli.Parser of benchmark `prog` (--help prints `doc`); with `json`, --json FILE and --overwrite."""
    p = cli.Parser(prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    if json:
        p.add_argument("--json", default=None, metavar="FILE", help="write the results to this JSON file")
        p.add_argument("--overwrite", action="store_true", help=f"replace a --json file written by {prog}")
    return p


def check_json(a, prog: str) -> str | None:
    """The --json path, checked now (UsageError): its folder exists and is writable, an existing
    file only with --overwrite and only one `prog` wrote."""
    return None if a.json is None else cli.check_output_file(a.json, a.overwrite, "--json", prog=prog)


def write_json(path: str | None, results: dict, prog: str) -> None:
    """`results` as strict JSON at `path` (if any), marked "program": prog."""
    if path is not None:
        cli.write_json(path, {"program": prog, **results})


def run(prog: str, fn, argv=None) -> int:
    """fn(argv) -> exit code, through `cli.run_main` (UsageError -> 2, signals -> 130 / 143)."""
    return cli.run_main(prog, fn, argv)


def comma_ints(text: str, what: str, minimum: int = 1, maximum: int = cli.MAX_COUNT) -> list[int]:
    """The integers of a comma list, each in minimum..maximum; UsageError naming option `what`."""
    try:
        v = [int(s) for s in text.split(",")]
    except ValueError:
        raise cli.UsageError(f"{what} must be comma-separated integers, got {text!r}") from None
    if any(x < minimum or x > maximum for x in v):
        raise cli.UsageError(f"{what} must be integers from {minimum}, at most {maximum}, got {text!r}")
    return v
