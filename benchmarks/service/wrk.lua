-- wrk script of benchmarks/service.py: POSTs a JSON body built per request, reports in JSON.
--
-- wrk -s wrk.lua URL -- MODE PATH PREFIX DIM [LIMITS | NONZERO]
--   MODE    noop | decide | reward | rank | pzreward (the Personalizer routes) | step | endstep
--           (a session's step, decided then rewarded with done: each session is one step)
--   PATH    the route, e.g. /v1/policies/bench-ucb/decide (pzreward: /personalizer/v1.0/events/,
--           to which <id>/reward is appended)
--   PREFIX  event ids are PREFIX-<thread>-<n>, n = 1, 2, ... in each thread (and session ids)
--   DIM     context length (0: no context; the no-op always sends DIM floats); rank: the number
--           of actions, each with a category, a price and a flag; step: the number of states
--   LIMITS  reward, pzreward and endstep: per thread, the ids PREFIX-<thread>-1..LIMIT known to
--           exist (comma separated); a thread that has used all of its ids stops, and its rate is
--           then taken over the time it ran (wrk itself would divide by the whole duration)
--   NONZERO decide only: how many of the DIM context values are set (the others are 0: sparse
--           contexts); all of them if not given
-- wrk calls request() once in thread 1 to check the script before sending anything, so that
-- thread's id 1 is never sent: neither decided nor rewarded.
-- Every thread draws its bodies from 64 contexts made in init(), so the per-request Lua work is
-- the same few string concatenations on every route, the no-op's included.

local ffi = require("ffi")
ffi.cdef [[
typedef struct { long tv_sec; long tv_nsec; } bench_timespec;
int clock_gettime(int clk_id, bench_timespec *tp);
]]
local CLOCK_MONOTONIC = 1
local timespec = ffi.new("bench_timespec")

local function now()
  ffi.C.clock_gettime(CLOCK_MONOTONIC, timespec)
  return tonumber(timespec.tv_sec) + tonumber(timespec.tv_nsec) * 1e-9
end

-- main state: one entry per thread ------------------------------------------------------------
local threads = {}

function setup(thread)
  table.insert(threads, thread)
  thread:set("tid", #threads)
end

-- thread states -------------------------------------------------------------------------------
counter, started_at, stopped_at = 0, 0, 0  -- globals: read back by done() via thread:get
local mode, path, prefix, dim, limit
local contexts = {}
local rewards = { "0.0", "1.0", "0.25", "12.5" }
local values = { "0.0", "1.0", "0.25", "0.5" }  -- Personalizer rewards lie in [-1, 1]
local actions = ""
local headers = { ["Content-Type"] = "application/json" }

function init(args)
  mode, path, prefix, dim = args[1], args[2], args[3], tonumber(args[4])
  if mode == "reward" or mode == "pzreward" or mode == "endstep" then
    local limits = {}
    for n in string.gmatch(args[5], "[^,]+") do
      limits[#limits + 1] = tonumber(n)
    end
    limit = limits[tid]
  end
  math.randomseed(tid)
  for i = 1, 64 do
    if mode == "rank" then  -- a visitor as Personalizer context features
      contexts[i] = string.format(
        '[{"user":{"tier":"t%d","visits":%d,"country":"c%d"}},{"device":{"mobile":%s}}]',
        i % 4, i % 10, i % 7, i % 2 == 0 and "true" or "false")
    elseif mode ~= "step" then
      local n = mode == "noop" and math.max(dim, 1) or dim
      local set = (mode == "decide" and args[5]) and tonumber(args[5]) or n
      local floats = {}
      for j = 1, n do
        floats[j] = "0"
      end
      for j = 1, set do  -- the first of every n/set positions, shifted by the context's number
        floats[(math.floor((j - 1) * n / set) + i) % n + 1] = string.format("%.6f", math.random())
      end
      contexts[i] = table.concat(floats, ",")
    end
  end
  if mode == "rank" then
    local list = {}
    for k = 1, dim do
      list[k] = string.format(
        '{"id":"page-%d","features":[{"category":"c%d","price":%.2f,"sale":%s}]}',
        k, k % 3, k / dim, k % 2 == 0 and "true" or "false")
    end
    actions = "[" .. table.concat(list, ",") .. "]"
  end
  prefix = prefix .. "-" .. tid .. "-"
end

function request()
  counter = counter + 1
  if counter == 1 then
    started_at = now()
  end
  local id, body, route = prefix .. counter, nil, path
  if mode == "noop" then
    body = '{"values":[' .. contexts[counter % 64 + 1] .. '],"name":"' .. id .. '"}'
  elseif mode == "rank" then
    body = '{"contextFeatures":' .. contexts[counter % 64 + 1] .. ',"actions":' .. actions ..
      ',"eventId":"' .. id .. '"}'
  elseif mode == "step" then
    body = '{"session_id":"' .. id .. '","state":' .. (counter % dim) .. ',"event_id":"' .. id ..
      '"}'
  elseif mode == "decide" then
    if dim > 0 then
      body = '{"context":[' .. contexts[counter % 64 + 1] .. '],"event_id":"' .. id .. '"}'
    else
      body = '{"event_id":"' .. id .. '"}'
    end
  else
    if counter > limit then  -- every known id is used: stop (a request still sent meanwhile
      if stopped_at == 0 then  -- is a duplicate reward for the last id, and is not counted)
        stopped_at = now()
        wrk.thread:stop()
      end
      id = prefix .. limit
    end
    if mode == "pzreward" then
      route = path .. id .. "/reward"
      body = '{"value":' .. values[counter % 4 + 1] .. "}"
    elseif mode == "endstep" then
      body = '{"event_id":"' .. id .. '","reward":' .. rewards[counter % 4 + 1] .. ',"done":true}'
    else
      body = '{"event_id":"' .. id .. '","reward":' .. rewards[counter % 4 + 1] .. "}"
    end
  end
  return wrk.format("POST", route, headers, body)
end

function done(summary, latency, requests)
  local parts = {}
  for _, thread in ipairs(threads) do
    parts[#parts + 1] = string.format(
      '{"tid":%d,"issued":%d,"started_at":%.6f,"stopped_at":%.6f}',
      thread:get("tid"), thread:get("counter"), thread:get("started_at"),
      thread:get("stopped_at"))
  end
  local e = summary.errors
  io.write(string.format(
    'RESULT {"requests":%d,"duration_us":%d,"p50_us":%d,"p90_us":%d,"p99_us":%d,' ..
    '"mean_us":%.1f,"max_us":%d,"errors":{"connect":%d,"read":%d,"write":%d,"status":%d,' ..
    '"timeout":%d},"finished_at":%.6f,"threads":[%s]}\n',
    summary.requests, summary.duration, latency:percentile(50), latency:percentile(90),
    latency:percentile(99), latency.mean, latency.max, e.connect, e.read, e.write, e.status,
    e.timeout, now(), table.concat(parts, ",")))
end
