"""`socnav export --study NAME --out FILE.zip`: the study's data as long-format CSV files."""

from __future__ import annotations

from pathlib import Path

import typer

from server.cli.app import app, print_json


@app.command()
def export(
    study: str = typer.Option(..., "--study", help="Study name (every version is exported)."),
    out: Path = typer.Option(..., "--out", help="The zip file to write."),
    database_url: str = typer.Option(None, "--database-url", help="Default: DATABASE_URL."),
) -> None:
    """Trials, samples, pedestrians, events, answers, rankings, notes, condition orders and
    measures as CSV with a data dictionary (README.md) and the study configuration
    (study.json); the export is recorded in the audit log. Prints a JSON summary."""
    import getpass

    from server.analysis.dataset import DatasetError
    from server.analysis.export import export_study
    from server.db.engine import make_engine, make_sessionmaker
    from server.settings import Settings

    url = database_url or Settings().database_url
    engine = make_engine(url)
    try:
        with make_sessionmaker(engine)() as db:
            out.parent.mkdir(parents=True, exist_ok=True)
            try:
                summary = export_study(db, study, out, actor=f"cli:{getpass.getuser()}"[:64])
            except DatasetError as exc:
                typer.echo(f"socnav export: {exc}", err=True)
                out.unlink(missing_ok=True)
                raise typer.Exit(2) from None
    finally:
        engine.dispose()
    print_json({"out": str(out), **summary})
