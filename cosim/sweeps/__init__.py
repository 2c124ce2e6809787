"""Built-in sweep specifications (``cosim sweep NAME`` runs ``NAME.toml`` from this folder)."""
