"""The Typer applications that the command modules attach to."""

import json
import sys
from typing import Any

import typer

app = typer.Typer(
    name="socnav",
    help="socnav-assist: shared-autonomy social navigation user studies.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(
    help="Benchmarks; each prints one JSON object.", no_args_is_help=True, add_completion=False
)
sim_app = typer.Typer(help="The simulated hall (sim/).", no_args_is_help=True, add_completion=False)
assist_app = typer.Typer(
    help="The SA-RVO assistant (assist/).", no_args_is_help=True, add_completion=False
)
app.add_typer(bench_app, name="bench")
app.add_typer(sim_app, name="sim")
app.add_typer(assist_app, name="assist")


def print_json(obj: Any) -> None:
    """Print one JSON object on stdout (the contract of every `--json` output)."""
    sys.stdout.write(json.dumps(obj, indent=2, sort_keys=False) + "\n")
    sys.stdout.flush()
