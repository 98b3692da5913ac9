-- wrk -s scripts/bench/wrk-compression.lua URL: POSTs $BODY to /v1/predict on every request, with
-- `Accept-Encoding: $ACCEPT` when ACCEPT is set and `Content-Encoding: $CONTENT_ENCODING` when that is set (BODY is
-- then the compressed file); prints wrk's counts and the bytes read as one JSON line at the end.
local f = assert(io.open(os.getenv("BODY") or "scene.json", "rb"))
wrk.method = "POST"
wrk.body = f:read("*a")
f:close()
wrk.headers["Content-Type"] = "application/json"
local accept = os.getenv("ACCEPT")
if accept and accept ~= "" then wrk.headers["Accept-Encoding"] = accept end
local coding = os.getenv("CONTENT_ENCODING")
if coding and coding ~= "" then wrk.headers["Content-Encoding"] = coding end
wrk.path = "/v1/predict"

function done(summary, latency, requests)
  local e = summary.errors
  io.write(string.format(
    '{"requests":%d,"seconds":%.3f,"rps":%.1f,"bytes_read":%d,"bytes_per_answer":%.1f,"p50_ms":%.2f,"p99_ms":%.2f,"non_2xx":%d,' ..
    '"errors":{"connect":%d,"read":%d,"write":%d,"timeout":%d}}\n',
    summary.requests, summary.duration / 1e6, summary.requests / (summary.duration / 1e6), summary.bytes,
    summary.bytes / math.max(summary.requests, 1), latency:percentile(50) / 1e3, latency:percentile(99) / 1e3,
    e.status, e.connect, e.read, e.write, e.timeout))
end
