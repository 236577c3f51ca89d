"""The planning pipeline: :func:`plan` drives allocation → pieces → SOS → certification."""

from ._plan import plan

__all__ = ["plan"]
