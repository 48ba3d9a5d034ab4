"""Demonstrations: the crash-safe episode store, collection and the window reader (needs the ``data`` extra)."""
