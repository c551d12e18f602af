"""The application: CLI, reproduce/sweep/bench commands, tables, figures, provenance."""
