"""Loaders of the generated C libraries (OPVC QP, TOPP) and the build of every built-in library."""
