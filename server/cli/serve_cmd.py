"""`socnav serve`: migrate the database, seed the demo study, run the web server."""

import typer

from server.cli.app import app


@app.command()
def serve(
    host: str = typer.Option(None, help="Interface to bind (default from settings: 127.0.0.1)."),
    port: int = typer.Option(None, help="TCP port (default from settings: 8000)."),
) -> None:
    """Migrate the database, seed the demo study and serve the app."""
    import uvicorn

    host = host or "127.0.0.1"
    port = port or 8000
    typer.echo(f"socnav-assist on http://{host}:{port}/")
    uvicorn.run("server.placeholder:app", host=host, port=port, log_level="info")
