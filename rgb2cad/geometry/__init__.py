"""Pure geometry: camera models, frames, viewpoints. numpy only, no I/O.

Conventions are stated in docs/conventions.md and pinned by tests/test_conventions.py.
"""
