"""Live sessions: the per-participant tick loop, the websockets and the recorder."""
