-- Record one decision: the event (for its reward), its deadline, and its log entry.
-- KEYS: model, event, pending, log, counters
-- ARGV: event_id, arm index, packed context, reward wait ms, event ttl ms, decision JSON, log cap,
--       '1' to defer activation (the event is 'inactive': rewards are ignored and nothing is
--       learned unless activate.lua activates it within its reward wait) or '0', and how its
--       rewards aggregate: 'earliest' or 'sum' (see reward.lua)
-- Returns {'ok'}, {'exists', stored decision JSON} (same event id again), or {'missing'}.
if redis.call('EXISTS', KEYS[1]) == 0 then
  return {'missing'}
end
local stored = redis.call('HGET', KEYS[2], 'decision')
if stored then
  return {'exists', stored}
end
local deadline = now_ms() + tonumber(ARGV[4])
local state = 'pending'
if ARGV[8] == '1' then state = 'inactive' end
redis.call('HSET', KEYS[2], 'arm', ARGV[2], 'x', ARGV[3], 'deadline', deadline,
  'epoch', redis.call('HGET', KEYS[1], 'epoch'), 'state', state, 'decision', ARGV[6],
  'aggregation', ARGV[9])
redis.call('PEXPIRE', KEYS[2], ARGV[5])
if state == 'pending' then
  redis.call('ZADD', KEYS[3], deadline, ARGV[1])
end
redis.call('XADD', KEYS[4], 'MAXLEN', '~', ARGV[7], '*', 'type', 'decision', 'data', ARGV[6])
redis.call('HINCRBY', KEYS[5], 'decisions', 1)
redis.call('HINCRBY', KEYS[5], 'decisions:' .. ARGV[2], 1)
return {'ok'}
