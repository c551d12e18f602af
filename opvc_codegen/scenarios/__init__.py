"""Built-in scenario TOML files (package data)."""
