-- wrk -s docker/wrk-predict.lua URL, with BODY=scene.json in the environment: POSTs the scene to /v1/predict on
-- every request, and prints wrk's own counts as one JSON line at the end (docker/deploy-test.py reads it).
local f = assert(io.open(os.getenv("BODY") or "scene.json", "rb"))
wrk.method = "POST"
wrk.body = f:read("*a")
f:close()
wrk.headers["Content-Type"] = "application/json"
wrk.path = "/v1/predict"

-- Each thread counts its answers that are not 2xx by status, and keeps the first one's body (its error code): a
-- failed check then says what failed, not only how many.
local threads = {}
function setup(thread)
  table.insert(threads, thread)
end

failed = {}
first_failure = ""
function response(status, headers, body)
  if status >= 300 then
    failed[status] = (failed[status] or 0) + 1
    if first_failure == "" then
      first_failure = string.sub(body or "", 1, 300)
    end
  end
end

function done(summary, latency, requests)
  local e = summary.errors
  local by_status, sample = {}, ""
  for _, thread in ipairs(threads) do
    for status, n in pairs(thread:get("failed")) do
      table.insert(by_status, string.format('"%d":%d', status, n))
    end
    if sample == "" then
      sample = thread:get("first_failure")
    end
  end
  io.write(string.format(
    '{"requests":%d,"seconds":%.3f,"rps":%.1f,"p50_ms":%.2f,"p99_ms":%.2f,"non_2xx":%d,' ..
    '"errors":{"connect":%d,"read":%d,"write":%d,"timeout":%d},"non_2xx_by_status":{%s},"first_non_2xx":"%s"}\n',
    summary.requests, summary.duration / 1e6, summary.requests / (summary.duration / 1e6),
    latency:percentile(50) / 1e3, latency:percentile(99) / 1e3, e.status, e.connect, e.read, e.write, e.timeout,
    table.concat(by_status, ","), (sample:gsub('[\\"]', "'"):gsub("%c", " "))))
end
