"""The planning pipeline: :func:`plan` drives allocation → pieces → SOS → certification;
:func:`evaluate` puts a plan on a robot."""

from ._evaluate import evaluate
from ._plan import plan
from ._respond import respond, split_simulation

__all__ = ["evaluate", "plan", "respond", "split_simulation"]
