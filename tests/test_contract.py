"""The request/response contract, directly: planner_core's JSON Schema is the one parser of
requests (PlanRequest, WarmStart, SimulationOptions), every field round-trips, bad input is
named by JSON pointer, validation is bounded, and the server serves the same schema."""

import copy
import json
import time

import jsonschema
import numpy as np
import pytest

import planner_core as pc
from planner_core.contract import _validate
from planner_core.sos import ConicStatus, map_clarabel_status
from server.api import OpenApi
from tests._requests import largest_warm_start, typical_request, wide_request

EVERY_FIELD = {
    "waypoints": [{"x": 0.0, "y": 0.0, "yaw": 0.25}, {"x": 1.5, "y": -0.5}, {"x": 2.0, "y": 1.0, "yaw": -1.0}],
    "limits": {"speed": 0.8, "yaw_rate": 3.0, "accel": 1.4, "yaw_accel": 4.0, "lean": 0.3, "base_speed": 0.9},
    "start": {"velocity": [0.1, -0.05, 0.2], "acceleration": [0.01, 0.02, 0.03],
              "jerk": [0.001, 0.0, -0.002], "snap": [0.0, 0.0001, 0.0]},
    "end": {"velocity": [0.0, 0.1, 0.0], "acceleration": [0.02, 0.0, 0.0],
            "jerk": [0.0, 0.0, 0.001], "snap": [0.0002, 0.0, 0.0]},
    "options": {"velocity_constraint": "sdsos", "sample_rate": 37.5, "durations": [2.5, 3.0],
                "time_weight": 2.0, "accel_weight": 0.03, "continuity_order": 3, "speed_limit": "isotropic",
                "isotropic_directions": 12, "accel_limit": "allocation", "solver": "cvxpy", "timeout_ms": 1234.0},
}

SIMULATION_EVERY_FIELD = {
    "sim_rate_hz": 2000.0, "control_rate_hz": 200.0, "q_diag": [1, 2, 3, 4, 5, 6, 7, 8], "r_diag": [0.1, 0.2, 0.3, 0.4],
    "linearization": "trajectory", "feedback": False, "initial_offset": [0.01, 0, 0, 0.02, 0, 0, 0, 0],
    "body_mass_scale": 1.2, "com_height_scale": 0.9, "sensor_noise_std": [0.001] * 8, "push_time_s": 1.5,
    "push_impulse_N_s": [2.0, -1.0], "push_height_m": 0.4, "saturate_torque": False, "settle_s": 2.0, "seed": 7,
}


def test_every_request_field_round_trips():
    req = pc.PlanRequest.from_dict(EVERY_FIELD)
    again = pc.PlanRequest.from_dict(req.to_dict())
    assert again == req
    assert req.options.velocity_constraint is pc.VelocityConstraint.SDSOS
    assert req.options.speed_limit is pc.SpeedLimit.ISOTROPIC and req.options.accel_limit is pc.AccelLimit.ALLOCATION
    assert req.start.snap == (0.0, 0.0001, 0.0) and req.end.jerk == (0.0, 0.0, 0.001)
    assert req.waypoints[1].yaw is None and req.options.durations == (2.5, 3.0)
    # every dataclass field was set away from its default, so the round trip covers them all
    for obj, default in ((req.limits, pc.Limits()), (req.options, pc.PlanOptions()),
                         (req.start, pc.BoundaryState()), (req.end, pc.BoundaryState())):
        for f in obj.__dataclass_fields__:
            assert getattr(obj, f) != getattr(default, f), f


def test_start_state_and_warm_start_round_trip():
    prev = pc.plan({"waypoints": EVERY_FIELD["waypoints"]})
    data = {"waypoints": EVERY_FIELD["waypoints"],
            "start": {"state": {"x": 0.1, "y": -0.2, "yaw": 0.3, "lean": 0.01, "vx": 0.2, "vy": 0.1,
                                "yaw_rate": 0.05, "lean_rate": -0.02}},
            "previous": prev.to_json(include_samples=False)}
    req = pc.PlanRequest.from_dict(data)
    assert req.start_state == pc.RobotState(0.1, -0.2, 0.3, 0.01, 0.2, 0.1, 0.05, -0.02)
    again = pc.PlanRequest.from_dict(req.to_dict())
    assert again == req
    ws, ws2 = req.previous, again.previous
    assert ws.certified_sides == ws2.certified_sides == prev.warm_start.certified_sides
    np.testing.assert_array_equal(ws2.allocation_x, prev.warm_start.allocation_x)
    assert pc.WarmStart.from_json(prev.warm_start.to_json()).pieces_per_axis == prev.warm_start.pieces_per_axis


def test_every_simulation_option_round_trips():
    opts = pc.SimulationOptions.from_dict(SIMULATION_EVERY_FIELD)
    assert pc.SimulationOptions.from_dict(opts.to_json()) == opts
    default = pc.SimulationOptions()
    for f in opts.__dataclass_fields__:
        assert getattr(opts, f) != getattr(default, f), f
    assert pc.SimulationOptions.from_dict({"preset": "realistic"}) == pc.SimulationOptions.realistic()
    assert pc.SimulationOptions.from_dict({"paper_gains": True}).q_diag == pc.PAPER_Q_DIAG


@pytest.mark.parametrize("data, pointer", [
    ({"waypoints": [{"x": 0, "y": 0}, {"x": 1, "y": 0}]}, "/waypoints/0/yaw"),
    ({"waypoints": [{"x": 0, "y": 0, "yaw": 0}]}, "/waypoints"),
    ({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": "1", "y": 0}]}, "/waypoints/1/x"),
    ({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0, "z": 0}]}, "/waypoints/1/z"),
    ({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0}], "limits": {"speed": 0}}, "/limits/speed"),
    ({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0}], "options": {"velocity_constraint": "fast"}},
     "/options/velocity_constraint"),
    ({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0}], "start": {"velocity": [1, 2]}}, "/start/velocity"),
    ({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0}], "options": {"durations": [1, 2]}},
     "/options/durations"),
    ({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 0, "y": 0, "yaw": 0}]}, "/waypoints/1"),
    ({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 1, "y": 0}], "bogus": 1}, "/bogus"),
])
def test_a_bad_request_names_the_field(data, pointer):
    """Schema violations and semantic checks alike come back as RequestError at the field."""
    with pytest.raises(pc.RequestError) as err:
        pc.PlanRequest.from_dict(data)
    assert pointer in [e.pointer for e in err.value.errors], err.value.errors
    assert all(e.message for e in err.value.errors)


def test_non_finite_numbers_are_rejected_by_the_semantic_checks():
    with pytest.raises(pc.RequestError) as err:
        pc.PlanRequest.from_dict({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": float("nan"), "y": 0}]})
    assert err.value.errors[0].pointer == "/waypoints/1/x"


def _stock_validator(definition: str) -> jsonschema.Draft202012Validator:
    """Plain jsonschema on the schema document as written: the reference verdict."""
    return jsonschema.Draft202012Validator({**pc.contract_schema(), "$ref": f"#/$defs/{definition}"})


_JUNK = ["x", None, True, [], {}, [1, 2, 3], 1e9, -1e9, 0, -1, 2.5, 0.5, 64, "box", {"x": 0, "y": 0}]


def _paths(node, path=()):
    yield path
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*path, i))


def _mutated(rng: np.random.Generator, data: dict) -> dict:
    """One random edit of ``data``: a value replaced by junk, a member added or removed, an
    array grown or shortened (mostly invalid, sometimes still valid)."""
    out = copy.deepcopy(data)
    paths = list(_paths(out))
    path = paths[int(rng.integers(len(paths)))]
    parent, node = None, out
    for p in path:
        parent, node = node, node[p]
    kind = int(rng.integers(4))
    if kind == 0 and parent is not None:
        parent[path[-1]] = copy.deepcopy(_JUNK[int(rng.integers(len(_JUNK)))])
    elif kind == 1 and isinstance(node, dict):
        node[str(rng.choice(["x", "bogus", "yaw", "speed", "state", "velocity", "warm_start"]))] = 1.0
    elif kind == 2 and isinstance(node, dict) and node:
        del node[list(node)[int(rng.integers(len(node)))]]
    elif isinstance(node, list):
        if node and rng.random() < 0.5:
            node.pop()
        else:
            node.append(copy.deepcopy(node[-1]) if node else 1.0)
    elif parent is not None:
        parent[path[-1]] = copy.deepcopy(_JUNK[int(rng.integers(len(_JUNK)))])
    return out


@pytest.fixture(scope="module")
def warm_response() -> dict:
    return pc.plan({"waypoints": EVERY_FIELD["waypoints"]}).to_json(include_samples=False)


def test_the_compiled_validator_agrees_with_jsonschema(warm_response):
    """jsonschema-rs decides validity (the fast path); on seeded valid requests and random
    edits of them, its verdict equals stock jsonschema's on the schema as written and the
    bounded Python walk's, which finds an error exactly when the instance is invalid."""
    rng = np.random.default_rng(11)
    stock = {d: _stock_validator(d) for d in ("PlanRequest", "SimulationOptions", "WarmStart")}
    seeds = [EVERY_FIELD, {"waypoints": EVERY_FIELD["waypoints"], "previous": warm_response},
             {"waypoints": EVERY_FIELD["waypoints"], "previous": warm_response["warm_start"]},
             {"waypoints": EVERY_FIELD["waypoints"], "start": {"state": {"x": 0, "y": 0, "yaw": 0, "lean": 0.1}}}]
    seeds += [wide_request(np.random.default_rng([5, i]), max_waypoints=8) for i in range(20)]
    seeds += [typical_request(np.random.default_rng([6, i])) for i in range(10)]
    cases = [("PlanRequest", s) for s in seeds]
    cases += [("SimulationOptions", SIMULATION_EVERY_FIELD), ("WarmStart", warm_response["warm_start"])]
    tally = {True: 0, False: 0}
    for definition, seed in cases:
        for instance in [seed] + [_mutated(rng, seed) for _ in range(40)]:
            want = stock[definition].is_valid(instance)
            assert _validate._fast_validator(definition).is_valid(instance) == want, (definition, instance)
            assert _validate._validator(definition).is_valid(instance) == want, (definition, instance)
            errors = _validate.contract_errors(definition, instance)
            assert (not errors) == want, (definition, instance, errors)
            assert all(e.pointer == "" or e.pointer.startswith("/") for e in errors)
            tally[want] += 1
    assert tally[True] > 100 and tally[False] > 500, tally  # both verdicts well exercised


def _arrays(node, path=""):
    if isinstance(node, dict):
        if node.get("type") == "array" or "array" in (node.get("type") or []) or "items" in node:
            yield path, node
        for k, v in node.items():
            yield from _arrays(v, f"{path}/{k}")
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _arrays(v, f"{path}/{i}")


def test_every_array_of_the_schema_is_bounded():
    unbounded = [p for p, node in _arrays(pc.contract_schema()["$defs"]) if "maxItems" not in node]
    assert not unbounded


def test_the_warm_start_bounds_hold_the_largest_allocation():
    """The schema's warm-start bounds (2048 values, 512 sides per axis) hold the allocation of
    the most segments a request may have (63), with its coupled (isotropic) constraints."""
    from planner_core.allocation import _trapezoid

    alloc = pc.contract_schema()["$defs"]["WarmStart"]["properties"]["allocation"]["properties"]
    n_seg = pc.MAX_WAYPOINTS - 1
    for coupled in (False, True):
        _, _, nx, n_eq, n_norm, n_ineq = _trapezoid._solver(n_seg, coupled)
        assert nx <= alloc["x"]["maxItems"] and nx <= alloc["lam_x"]["maxItems"]
        assert n_eq + n_norm + n_ineq <= alloc["lam_g"]["maxItems"]
    sides = pc.contract_schema()["$defs"]["WarmStart"]["properties"]["certified_sides"]["items"]
    assert 2 * 3 * n_seg <= sides["maxItems"]  # two sides of at most three pieces per segment


def test_the_largest_valid_warm_start_is_checked_quickly():
    data = {"waypoints": EVERY_FIELD["waypoints"], "previous": largest_warm_start()}
    t0 = time.process_time()
    req = pc.PlanRequest.from_dict(data)
    ok_s = time.process_time() - t0
    assert req.previous.allocation_x.shape == (2048,)
    data["previous"]["allocation"]["lam_g"][-1] = "1"
    t0 = time.process_time()
    with pytest.raises(pc.RequestError) as err:
        pc.PlanRequest.from_dict(data)
    bad_s = time.process_time() - t0
    assert err.value.errors[0].pointer == "/previous/allocation/lam_g/2047", err.value.errors
    assert ok_s < 0.5 and bad_s < 0.5  # CPU, generous on a loaded machine; the figures print
    print(f"\nlargest warm start: valid {ok_s * 1e3:.1f} ms, invalid {bad_s * 1e3:.1f} ms CPU")


def test_validation_of_a_huge_body_is_bounded():
    """A 1 MB array of junk fails on its length with a bounded number of errors, quickly."""
    ok = {"x": 0.0, "y": 0.0, "yaw": 0.0}
    for body, pointer in (({"waypoints": [1] * 340_000}, "/waypoints"),
                          ({"waypoints": [ok] * 60_000}, "/waypoints"),
                          ({"waypoints": [ok, {"x": 1, "y": 0}], "options": {"durations": [0.5] * 250_000}},
                           "/options/durations"),
                          ({"waypoints": [ok, {"x": 1, "y": 0}],
                            "previous": {**largest_warm_start(), "certified_sides": [[[0, 1]] * 100_000] * 3}},
                           "/previous/certified_sides/0")):
        t0 = time.process_time()
        with pytest.raises(pc.RequestError) as err:
            pc.PlanRequest.from_dict(body)
        cpu_s = time.process_time() - t0
        assert len(err.value.errors) <= pc.contract.MAX_ERRORS
        assert err.value.errors[0].pointer == pointer, err.value.errors
        assert cpu_s < 0.5, pointer  # generous on a loaded machine; the figure prints
        print(f"\n{pointer}: rejected in {cpu_s * 1e3:.1f} ms CPU")


def test_limits_come_from_the_schema():
    limits = pc.contract_schema()["x-limits"]
    assert limits["max_waypoints"] == pc.MAX_WAYPOINTS and limits["max_samples"] == pc.MAX_SAMPLES
    wp = pc.contract_schema()["$defs"]["PlanRequest"]["properties"]["waypoints"]
    assert wp["maxItems"] == pc.MAX_WAYPOINTS
    res = pc.plan({"waypoints": [{"x": 0, "y": 0, "yaw": 0}, {"x": 5, "y": 0}]})
    with pytest.raises(pc.RequestError) as err:
        res.sample(pc.MAX_SAMPLES / res.duration)
    assert err.value.errors[0].pointer == "/options/sample_rate"


def test_enums_and_schema_agree():
    defs = pc.contract_schema()["$defs"]
    opts = defs["PlanOptions"]["properties"]
    for key, enum in (("velocity_constraint", pc.VelocityConstraint), ("speed_limit", pc.SpeedLimit),
                      ("accel_limit", pc.AccelLimit)):
        assert opts[key]["enum"] == [m.value for m in enum], key
    assert set(defs["SimulationOptions"]["properties"]) == {*pc.SimulationOptions.__dataclass_fields__,
                                                            "preset", "paper_gains"}


def test_the_server_serves_the_contract_schema():
    api = OpenApi()
    contract = pc.contract_schema()
    served = json.loads(api.raw_bytes)
    for name, definition in contract["$defs"].items():
        as_component = json.loads(json.dumps(definition).replace("#/$defs/", "#/components/schemas/"))
        assert served["components"]["schemas"][name] == as_component, name
    assert {k: served["x-limits"][k] for k in contract["x-limits"]} == contract["x-limits"]
    bad = {"waypoints": [{"x": 0, "y": 0}]}
    assert api.errors("PlanRequest", bad) == pc.schema_errors("PlanRequest", bad)


def test_an_inaccurate_infeasibility_is_not_a_proof():
    """Clarabel's Almost*Infeasible maps to INACCURATE (retried, then solver_failed), never to
    INFEASIBLE (a 422 'no trajectory meets these limits')."""
    assert map_clarabel_status("PrimalInfeasible") is ConicStatus.INFEASIBLE
    assert map_clarabel_status("AlmostPrimalInfeasible") is ConicStatus.INACCURATE
    assert map_clarabel_status("AlmostDualInfeasible") is ConicStatus.INACCURATE
    assert map_clarabel_status("AlmostSolved") is ConicStatus.INACCURATE


def test_responses_conform_to_the_schema_and_it_names_every_diagnostic():
    """Real responses (guaranteed with a base-speed limit, the paper's allocation mode, the
    unconstrained mode) validate against PlanResponse, whose
    Diagnostics admits no member it does not describe; and it describes every member the
    result types write."""
    defs = pc.contract_schema()["$defs"]
    described = set(defs["Diagnostics"]["properties"])
    written = {*pc.Diagnostics.__dataclass_fields__, "robot_limits_ok"}
    written |= {"max_lean", "max_torque", "torque_limit_exceeded", "flatness_residual", "flatness_residual_Nm",
                "max_yaw_rate_singularity_ratio", "max_base_speed", "max_wheel_speed", "lean_map",
                "max_lean_correction"}  # TrajectorySummary.to_json, with samples
    assert described == written
    wps = EVERY_FIELD["waypoints"]
    seen: set[str] = set()
    for request in ({"waypoints": wps, "limits": {"base_speed": 0.8}},
                    {"waypoints": wps, "options": {"accel_limit": "allocation"}},
                    {"waypoints": wps, "options": {"velocity_constraint": "none"}}):
        body = json.loads(json.dumps(pc.plan(request).to_json()))
        assert _validate.contract_errors("PlanResponse", body) == [], request
        assert _stock_validator("PlanResponse").is_valid(body), request
        seen |= set(body["diagnostics"])
        diag = body["diagnostics"]
        if request.get("options", {}).get("velocity_constraint") == "none":  # no limits, no check
            assert diag["segments"] == [] and diag["robot_limits"] is None and diag["robot_limits_ok"] is None
        else:
            assert len(diag["segments"]) == len(wps) - 1
            assert diag["robot_limits_ok"] is diag["robot_limits"]["ok"]
    assert seen == described  # every described member is written by some response
    bad = json.loads(json.dumps(pc.plan({"waypoints": wps}).to_json()))
    bad["diagnostics"]["segments"][0]["binding"] = "gravity"
    assert [e.pointer for e in _validate.contract_errors("PlanResponse", bad)] == ["/diagnostics/segments/0/binding"]


def test_base64_samples_are_the_list_samples_bit_for_bit():
    """``sample_encoding: base64`` packs each sample array; unpacked, every value equals the
    list form's exactly, both forms validate against PlanResponse, and nothing else differs."""
    from planner_core.contract._result import unpack_f64

    request = {"waypoints": EVERY_FIELD["waypoints"], "sample_encoding": "base64"}
    res = pc.plan(request)  # the member is the response's form only: the request plans as without it
    assert res.request == pc.PlanRequest.from_dict({"waypoints": EVERY_FIELD["waypoints"]})
    lists = json.loads(json.dumps(res.to_json()))
    packed = json.loads(json.dumps(res.to_json(sample_encoding="base64")))
    for body in (lists, packed):
        assert _validate.contract_errors("PlanResponse", body) == []
        assert _stock_validator("PlanResponse").is_valid(body)
    a, b = lists["samples"], packed["samples"]
    n = len(a["t"])
    assert b["encoding"] == "base64-f64le" and b["count"] == n > 10
    assert np.array_equal(unpack_f64(b["t"]), np.array(a["t"]))
    assert set(b["flat"]) == set(a["flat"]) and set(b["state"]) == set(a["state"])
    for k in a["flat"]:
        assert np.array_equal(unpack_f64(b["flat"][k], 3), np.array(a["flat"][k])), k
    for k in a["state"]:
        assert np.array_equal(unpack_f64(b["state"][k]), np.array(a["state"][k])), k
    assert b["torque_columns"] == len(a["torque"][0])
    assert np.array_equal(unpack_f64(b["torque"], b["torque_columns"]), np.array(a["torque"]))
    strip = ("samples", "diagnostics")
    assert {k: v for k, v in lists.items() if k not in strip} == {k: v for k, v in packed.items() if k not in strip}
    # without the robot model: flat samples only, packed the same way
    flat_only = res.to_json(model=None, sample_encoding="base64")["samples"]
    assert set(flat_only) == {"encoding", "count", "t", "flat"}
    bad = {**packed, "samples": {**b, "t": [0.0]}}
    assert _validate.contract_errors("PlanResponse", bad) != []
    with pytest.raises(ValueError, match="sample_encoding"):
        res.to_json(sample_encoding="msgpack")
    with pytest.raises(pc.RequestError) as ei:
        pc.PlanRequest.from_dict({**request, "sample_encoding": "hex"})
    assert [e.pointer for e in ei.value.errors] == ["/sample_encoding"]
