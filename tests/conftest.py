"""Test-suite settings: hypothesis runs derandomized so that every run sees the same examples
(the project promises the same numbers run after run; a failing example reproduces exactly)."""

from hypothesis import settings

settings.register_profile("opvc", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("opvc")
