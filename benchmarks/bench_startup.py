"""Start-up of the ``workbench`` command line against the floor a Python CLI can reach.

Each row is the wall-clock time of a fresh process (median and range of ``--repeats`` runs,
after one warm-up run that writes the bytecode caches):

* ``workbench reconstruct --help`` and ``workbench --help`` / ``model --help`` (the latter load
  the plugins' commands to list them) -- the issue 19 target is < 0.5 s;
* the same help through typer's parser (the workbench's direct help page switched off: what a
  plain typer app pays, as typer 0.29 builds pydantic adapters while parsing);
* references: a bare interpreter, a one-command typer app's ``--help``, ``import numpy``.

    python benchmarks/bench_startup.py [--repeats N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

TYPER_HELLO = "import typer\napp = typer.Typer()\n@app.command()\ndef hello(name: str = 'arm'):\n    print(name)\napp(['--help'])"
PARSED_HELP = (
    "import sys, importlib; import workbench.cli; main = importlib.import_module('workbench.cli.main');"
    "main._help_page = lambda argv: None; sys.exit(main.main(sys.argv[1:]))"
)


def cases() -> list[tuple[str, list[str]]]:
    python = sys.executable
    return [
        ("workbench reconstruct --help", [python, "-m", "workbench.cli", "reconstruct", "--help"]),
        ("workbench --help (lists plugins)", [python, "-m", "workbench.cli", "--help"]),
        ("workbench model --help (lists plugins)", [python, "-m", "workbench.cli", "model", "--help"]),
        ("reconstruct --help through typer's parser", [python, "-c", PARSED_HELP, "reconstruct", "--help"]),
        ("python -c pass", [python, "-c", "pass"]),
        ("one-command typer app --help", [python, "-c", TYPER_HELLO]),
        ("python -c 'import numpy'", [python, "-c", "import numpy"]),
    ]


def wall_times(command: list[str], repeats: int) -> list[float]:
    environment = {**os.environ, "TYPER_USE_RICH": "0"}
    environment.pop("PYTHONDONTWRITEBYTECODE", None)  # a user's machine keeps its bytecode caches
    subprocess.run(command, capture_output=True, env=environment, check=True)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        subprocess.run(command, capture_output=True, env=environment, check=True)
        times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}; median (min-max) of {args.repeats} runs, s")
    results = {}
    for name, command in cases():
        times = wall_times(command, args.repeats)
        results[name] = statistics.median(times)
        print(f"{name:<45} {results[name]:6.3f} ({min(times):.3f}-{max(times):.3f})")
    ours, parsed = results["workbench reconstruct --help"], results["reconstruct --help through typer's parser"]
    print(f"reconstruct --help: {parsed / ours:.2f}x faster than through the parser; target < 0.5 s: {'met' if ours < 0.5 else 'NOT met'}")


if __name__ == "__main__":
    main()
