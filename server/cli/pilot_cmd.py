"""`socnav pilot`: simulated participants walk a study's whole protocol through the real server.

socnav pilot --participants 6 [--study NAME] [--url URL] [--speed X] [--seed S] [--json]
"""

from __future__ import annotations

import typer

from server.cli.app import app, print_json


@app.command()
def pilot(
    participants: int = typer.Option(
        ..., "--participants", min=1, max=64, help="How many simulated participants."
    ),
    study: str = typer.Option(None, "--study", help="Study name (default: the demo study)."),
    url: str = typer.Option(
        None,
        "--url",
        help="A running server (log in with --username / --password). Default: start one on "
        "a new SQLite file (or --database-url) with SOCNAV_TIME_SCALE=--speed, and use the "
        "demo login it prints.",
    ),
    username: str = typer.Option(
        "demo", "--username", help="Experimenter who enrols the participants (with --url)."
    ),
    password: str = typer.Option(
        None,
        "--password",
        envvar="SOCNAV_ADMIN_PASSWORD",
        help="That experimenter's password (with --url, or an existing --database-url).",
    ),
    speed: float = typer.Option(
        10.0,
        "--speed",
        min=0.1,
        max=20.0,
        help="Sim seconds per wall second of the server started here (pilots only); with "
        "--url, say the server's SOCNAV_TIME_SCALE.",
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the operator and response models."),
    database_url: str = typer.Option(
        None, "--database-url", help="Database of the server started here (default: SQLite)."
    ),
    compliance: float = typer.Option(
        None,
        "--compliance",
        min=0.0,
        max=1.0,
        help="How much every operator follows every cue (default: each participant's own "
        "per-cue compliance, drawn from the population).",
    ),
    frames: bool = typer.Option(
        False, "--frames/--no-frames", help="Acknowledge every camera frame (full render load)."
    ),
    breaks: float = typer.Option(0.1, "--breaks", min=0.0, max=1.0, help="Break chance per trial."),
    reconnects: float = typer.Option(
        0.1, "--reconnects", min=0.0, max=1.0, help="Chance per trial of a dropped connection."
    ),
    shards: int = typer.Option(2, "--shards", min=1, max=64, help="Shards of the server started."),
    as_json: bool = typer.Option(False, "--json", help="Only the final JSON summary on stdout."),
) -> None:
    """Run N simulated participants (each its own process: operator model, response model,
    the bridge's sim handle in haptic conditions) through consent, familiarization, learning,
    testing with questionnaires, and the post-study rankings. Prints progress, then a JSON
    summary (participants completed, trials, wall time, the database)."""
    from server.pilot.run import PilotOptions, run_pilot

    opts = PilotOptions(
        participants=participants,
        study=study,
        url=url,
        speed=speed,
        seed=seed,
        database_url=database_url,
        compliance=compliance,
        watch_frames=frames,
        break_probability=breaks,
        reconnect_probability=reconnects,
        shards=shards,
        login=(username, password) if password else None,
    )

    def say(line: str) -> None:
        typer.echo(line, err=as_json)

    try:
        summary = run_pilot(opts, say)
    except (ValueError, TimeoutError, RuntimeError) as exc:
        typer.echo(f"socnav pilot: {exc}", err=True)
        raise typer.Exit(2) from None
    if summary["database_url"]:
        summary["analyze"] = (
            f"DATABASE_URL='{summary['database_url']}' ./socnav analyze "
            f"--study '{summary['study']}' --out pilot-results"
        )
    print_json(summary)
    if summary["completed"] != summary["participants"]:
        raise typer.Exit(1)
