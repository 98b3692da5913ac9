-- wrk -s docker/wrk-predict.lua URL, with BODY=scene.json in the environment: POSTs the scene to /v1/predict on
-- every request, and prints wrk's own counts as one JSON line at the end (docker/deploy-test.py reads it).
local f = assert(io.open(os.getenv("BODY") or "scene.json", "rb"))
wrk.method = "POST"
wrk.body = f:read("*a")
f:close()
wrk.headers["Content-Type"] = "application/json"
wrk.path = "/v1/predict"

function done(summary, latency, requests)
  local e = summary.errors
  io.write(string.format(
    '{"requests":%d,"seconds":%.3f,"rps":%.1f,"p50_ms":%.2f,"p99_ms":%.2f,"non_2xx":%d,' ..
    '"errors":{"connect":%d,"read":%d,"write":%d,"timeout":%d}}\n',
    summary.requests, summary.duration / 1e6, summary.requests / (summary.duration / 1e6),
    latency:percentile(50) / 1e3, latency:percentile(99) / 1e3, e.status, e.connect, e.read, e.write, e.timeout))
end
