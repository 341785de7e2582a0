"""SA-RVO: the socially-aware assistant (paper section III-A..C) and its guidance cues.

Depends on `sim` (state snapshots and layouts) only; knows nothing of the server.
"""
