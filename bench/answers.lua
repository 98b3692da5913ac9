-- wrk -s bench/answers.lua URL, with BODY (a file), CONTENT_TYPE and ACCEPT in the environment: POSTs the file to
-- /v1/predict on every request (scripts/bench/answers.sh).
local f = assert(io.open(os.getenv("BODY"), "rb"))
wrk.method = "POST"
wrk.body = f:read("*a")
f:close()
wrk.headers["Content-Type"] = os.getenv("CONTENT_TYPE") or "application/json"
if os.getenv("ACCEPT") and os.getenv("ACCEPT") ~= "" then
  wrk.headers["Accept"] = os.getenv("ACCEPT")
end
wrk.path = "/v1/predict"
