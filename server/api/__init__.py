"""The planning service's HTTP API: a hardened standard-library HTTP/1.1 server in front
of a pool of solver processes. Started by ``cmd-planner serve`` (see ``server/__main__.py``).

Does not import :mod:`server.scene`; uses :mod:`planner_core` only.
"""

from ._http import HttpLimits, HttpServer, Request, Response, Route
from ._http_parse import HttpError, RequestHead
from ._pool import FairQueue, Job, QueueFullError, WorkerPool
from ._problem import PROBLEM_JSON, problem_body, problem_bytes
from ._schema import WEB_ASSETS, OpenApi
from ._service import FAULT_ENV, OPEN_PATHS, TOKEN_ENV, ApiServer, ServerConfig
from ._solver_process import MAX_SAMPLES
from ._strict_json import JsonError, JsonShapeError, ShapeLimits, loads_strict

__all__ = [
    "FAULT_ENV",
    "MAX_SAMPLES",
    "OPEN_PATHS",
    "PROBLEM_JSON",
    "TOKEN_ENV",
    "WEB_ASSETS",
    "ApiServer",
    "FairQueue",
    "HttpError",
    "HttpLimits",
    "HttpServer",
    "Job",
    "JsonError",
    "JsonShapeError",
    "OpenApi",
    "QueueFullError",
    "Request",
    "RequestHead",
    "Response",
    "Route",
    "ServerConfig",
    "ShapeLimits",
    "WorkerPool",
    "loads_strict",
    "problem_body",
    "problem_bytes",
]
