"""Thin typer commands, one module a subcommand; each exposes ``register(app)``."""
