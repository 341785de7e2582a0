"""`python -m server.cli` runs the socnav CLI."""

from server.cli import main

main()
