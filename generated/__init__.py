"""Generated C sources (import package ``opvc_generated``); regenerate with ``opvc codegen``."""
