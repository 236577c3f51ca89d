"""Scratch (phase A of the limits issue): the certified default wired from the current
pipeline's private stages, until it moves into planner_core's pipeline."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

import planner_core as pc
from planner_core import _plan as P
from planner_core._allocation import allocate
from planner_core._robot_limits import RobotLimits, check_trajectory
from planner_core._timing import TimingSettings, fit_durations
from planner_core._types import AccelLimit, SpeedLimit


SPLIT = [0.5, 0.0, 0.5]


def plan_certified(reqd: dict, settings: TimingSettings = TimingSettings(), robot_limits: bool = True):
    t_start = time.perf_counter()
    req = pc.PlanRequest.from_dict(reqd)
    req = dataclasses.replace(req, options=dataclasses.replace(req.options, accel_limit=AccelLimit.GUARANTEED))
    P._check_boundaries(req)
    singular, _ = P.robot_singularity_rad_s()
    opts = req.options
    alloc = allocate(
        req.positions(), req.limits.velocity_vector(), req.limits.accel_vector(),
        req.start.derivatives()[0], req.end.derivatives()[0], accel_weight=opts.accel_weight,
        coupled_xy=opts.speed_limit == SpeedLimit.ISOTROPIC,
        planar_speed_factor=float(np.cos(np.pi / (2 * opts.isotropic_directions))))
    t_alloc = (time.perf_counter() - t_start) * 1e3
    saved = P.TIME_STRETCHES
    model = pc.default_model()
    lim = RobotLimits.from_model(model)

    def solve(T, prev):
        g = T / alloc.segment_durations_s
        ph = np.tile(np.array(SPLIT)[None, None, :], (3, len(T), 1)) * T[None, :, None]
        a = dataclasses.replace(alloc, segment_durations_s=T, phase_durations_s=ph,
                                phase_accel=alloc.phase_accel / g[None, :, None] ** 2)
        ws = prev.warm_start if prev is not None else None
        return P._plan_from_allocation(req, a, t_start, t_alloc, None, singular, 1.0, ws, ())

    def check(res):
        return check_trajectory(res.trajectory, model, lim)[0]

    try:
        res, chk, rep = fit_durations(solve, alloc.segment_durations_s, settings, check if robot_limits else None)
    finally:
        P.TIME_STRETCHES = saved
    return res, chk, rep, (time.perf_counter() - t_start) * 1e3
