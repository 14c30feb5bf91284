"""One library function per CLI command; the typer layer in cli.py stays thin."""
