"""Analysis: statistics, tables, figures, exports (pure functions + thin I/O)."""
