"""Schemathesis checks of pedcast's own, loaded by tests/it/conformance.rs (SCHEMATHESIS_HOOKS)."""

import schemathesis

# The 422 codes a request that fits openapi.yaml can still get: rules about the scene as a whole, which a schema
# cannot state, and the server's configurable limits. Everything else that is refused (num_samples out of range,
# coordinates, timestamps beyond ±1e10, unknown agent types, empty frames, too many scenes) the schema states, so a
# schema-valid request must never get it.
RULES_BEYOND_THE_SCHEMA = {
    "timestamps_not_increasing",
    "time_unit_suspect",
    "duplicate_agent_id",
    "insufficient_history",
    "too_many_frames",
    "too_many_agents",
    "too_many_pedestrians",
    "too_many_vehicles",
    "too_many_pairs",
    "scene_too_costly",
    # plans whose ids repeat or name a pedestrian, or whose positions are out of the coordinate range
    "invalid_plan",
    # GET /v1/synth: a scene over the body size limit
    "parameter_out_of_range",
}


@schemathesis.check
def valid_requests_are_refused_only_for_rules_beyond_the_schema(ctx, response, case):
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive or response.status_code != 422:
        return
    code = response.json()["error"]["code"]
    if code not in RULES_BEYOND_THE_SCHEMA:
        raise AssertionError(f"a request that fits the schema was refused with 422 {code}, a rule the schema states")
