-- wrk -s bench/v2-infer.lua: POSTs the file $BODY (JSON) to $V2_PATH on every request (scripts/bench/v2.sh).
local f = assert(io.open(os.getenv("BODY") or "body.json", "rb"))
wrk.method = "POST"
wrk.body = f:read("*a")
f:close()
wrk.headers["Content-Type"] = "application/json"
wrk.path = os.getenv("V2_PATH") or "/v2/models/si-pvi-conv/infer"
