"""Process-local Prometheus metrics (text exposition format 0.0.4), no client library."""

from __future__ import annotations

import bisect
import itertools
import threading
from collections.abc import Callable

LATENCY_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)
"""Upper bounds of the request-latency histogram, s."""


def _labels(d: dict[str, str]) -> str:
    if not d:
        return ""
    esc = (v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") for v in d.values())
    return "{" + ",".join(f'{k}="{v}"' for k, v in zip(d.keys(), esc, strict=True)) + "}"


class Metrics:
    """Counters and a latency histogram, guarded by one lock."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.requests: dict[tuple[str, str, str], int] = {}
        self.latency: dict[str, list[int]] = {}
        """Per route, observations per bucket (not cumulative: :meth:`render` sums them)."""
        self.latency_sum: dict[str, float] = {}
        self.latency_count: dict[str, int] = {}
        self.outcomes: dict[str, int] = {}
        self.connections: dict[str, int] = {}
        self.gauges: dict[str, Callable[[], float]] = {}
        self.gauge_help: dict[str, str] = {}
        self.counter_fns: dict[str, tuple[str, Callable[[], dict[str, int]], str]] = {}

    def observe_request(self, route: str, method: str, status: int, seconds: float) -> None:
        with self._lock:
            key = (route, method, str(status))
            self.requests[key] = self.requests.get(key, 0) + 1
            # one bucket per observation, the first bound >= seconds (past the last: only +Inf),
            # summed on render: a bisection instead of 14 comparisons on every request
            buckets = self.latency.setdefault(route, [0] * len(LATENCY_BUCKETS_S))
            i = bisect.bisect_left(LATENCY_BUCKETS_S, seconds)
            if i < len(buckets):
                buckets[i] += 1
            self.latency_sum[route] = self.latency_sum.get(route, 0.0) + seconds
            self.latency_count[route] = self.latency_count.get(route, 0) + 1

    def outcome(self, outcome: str) -> None:
        with self._lock:
            self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1

    def connection(self, event: str) -> None:
        with self._lock:
            self.connections[event] = self.connections.get(event, 0) + 1

    def gauge(self, name: str, help_text: str, fn: Callable[[], float]) -> None:
        self.gauges[name] = fn
        self.gauge_help[name] = help_text

    def counter_family(self, name: str, help_text: str, label: str, fn: Callable[[], dict[str, int]]) -> None:
        self.counter_fns[name] = (help_text, fn, label)

    def render(self) -> str:
        out: list[str] = []
        with self._lock:
            out += ["# HELP cmd_planner_http_requests_total HTTP requests by route, method and status.",
                    "# TYPE cmd_planner_http_requests_total counter"]
            for (route, method, status), n in sorted(self.requests.items()):
                out.append(f"cmd_planner_http_requests_total{_labels({'route': route, 'method': method, 'status': status})} {n}")
            out += ["# HELP cmd_planner_http_request_duration_seconds Time from first byte to response, s.",
                    "# TYPE cmd_planner_http_request_duration_seconds histogram"]
            for route in sorted(self.latency):
                cum = list(itertools.accumulate(self.latency[route]))
                for b, n in zip(LATENCY_BUCKETS_S, cum, strict=True):
                    out.append(f"cmd_planner_http_request_duration_seconds_bucket{_labels({'route': route, 'le': repr(b)})} {n}")
                cnt = self.latency_count[route]
                out.append(f"cmd_planner_http_request_duration_seconds_bucket{_labels({'route': route, 'le': '+Inf'})} {cnt}")
                out.append(f"cmd_planner_http_request_duration_seconds_sum{_labels({'route': route})} {self.latency_sum[route]:.6f}")
                out.append(f"cmd_planner_http_request_duration_seconds_count{_labels({'route': route})} {cnt}")
            out += ["# HELP cmd_planner_solver_outcomes_total Solver outcomes (ok, infeasible, deadline, solver_crashed, ...).",
                    "# TYPE cmd_planner_solver_outcomes_total counter"]
            for k, n in sorted(self.outcomes.items()):
                out.append(f"cmd_planner_solver_outcomes_total{_labels({'outcome': k})} {n}")
            out += ["# HELP cmd_planner_connections_total Connections accepted or rejected at the cap.",
                    "# TYPE cmd_planner_connections_total counter"]
            for k, n in sorted(self.connections.items()):
                out.append(f"cmd_planner_connections_total{_labels({'event': k})} {n}")
        for name, (help_text, fn, label) in sorted(self.counter_fns.items()):
            out += [f"# HELP {name} {help_text}", f"# TYPE {name} counter"]
            for k, n in sorted(fn().items()):
                out.append(f"{name}{_labels({label: k})} {n}")
        for name, fn in sorted(self.gauges.items()):
            out += [f"# HELP {name} {self.gauge_help[name]}", f"# TYPE {name} gauge", f"{name} {fn():g}"]
        return "\n".join(out) + "\n"
