"""`socnav bridge` (the joystick bridge, same options as `socnav-bridge`) and `bench bridge`."""

from __future__ import annotations

from typing import Annotated

import typer

from bridge.cli import run as bridge_run
from server.cli.app import app, bench_app, print_json

app.command(
    "bridge",
    help="Run the joystick bridge (Falcon, serial, HID or simulated handle) against a server.",
)(bridge_run)


@bench_app.command("bridge")
def bench_bridge(
    json_out: Annotated[bool, typer.Option("--json", help="Print the JSON object.")] = False,
    duration: Annotated[float, typer.Option("--duration", help="Seconds measured.")] = 10.0,
    kills: Annotated[int, typer.Option("--kills", help="Server kills for the watchdog.")] = 3,
    server_cmd: Annotated[
        str | None,
        typer.Option(
            "--server-cmd",
            help="Command starting a killable device-channel server that prints 'ready PORT' "
            "(default: the bridge's protocol test peer).",
        ),
    ] = None,
) -> None:
    """Force loop rate and period, setpoint age and watchdog time with the sim device."""
    import shlex

    from bridge.bench import run_bench

    if duration < 10.0:
        typer.echo(
            "bench bridge: --duration below 10 s is not the contract; running anyway", err=True
        )
    result = run_bench(
        duration_s=duration,
        kills=max(1, kills),
        server_cmd=shlex.split(server_cmd) if server_cmd else None,
    )
    if json_out:
        print_json(result)
    else:
        for k, v in result.items():
            typer.echo(f"{k}: {v}")
