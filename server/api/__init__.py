"""The planning service's HTTP API: a hardened standard-library HTTP/1.1 server in front
of a pool of solver processes. Started by ``cmd-planner serve`` (see ``server/__main__.py``).

Does not import :mod:`server.scene`; uses :mod:`planner_core` only.
"""

from ._http import HttpLimits, HttpServer, Request, Response
from ._pool import Job, QueueFullError, WorkerPool
from ._schema import WEB_ASSETS, OpenApi
from ._service import FAULT_ENV, ApiServer, ServerConfig
from ._strict_json import JsonError, loads_strict
from ._worker import MAX_SAMPLES

__all__ = [
    "FAULT_ENV",
    "MAX_SAMPLES",
    "WEB_ASSETS",
    "ApiServer",
    "HttpLimits",
    "HttpServer",
    "Job",
    "JsonError",
    "OpenApi",
    "QueueFullError",
    "Request",
    "Response",
    "ServerConfig",
    "WorkerPool",
    "loads_strict",
]
