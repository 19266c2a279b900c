"""Examples that extend mavswarm from outside the package (see docs/schemes.md)."""
