"""The planning pipeline: :func:`plan` drives allocation → pieces → SOS → certification;
:func:`evaluate` puts a plan on a robot."""

from ._bounds import duration_lower_bound_s, refuse_sample_cap
from ._evaluate import evaluate
from ._plan import plan
from ._respond import respond, split_simulation

__all__ = ["duration_lower_bound_s", "evaluate", "plan", "refuse_sample_cap", "respond", "split_simulation"]
