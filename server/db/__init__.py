"""Database: SQLAlchemy 2 models and engine."""
