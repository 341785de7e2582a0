"""Simulated pilot participants: an operator model, a response model, and clients that walk a
study's whole protocol through the server's public HTTP and websocket APIs (docs/pilot.md)."""
