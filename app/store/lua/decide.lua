-- Record one decision: its log entry, the event (for its reward; it keeps the id of the log entry
-- and, as they come, its outcome and the counts of rewards not learned, for the export's join),
-- its deadline and what learning it needs.
-- KEYS: model, event, pending, log, counters, pending data
-- ARGV: event_id, arm index, packed context, reward wait ms, event ttl ms, the decision's answer
--       JSON (what a repeated decide returns), its log entry JSON (the answer with the context),
--       log cap, '1' to defer activation (the event is 'inactive': rewards are ignored and
--       nothing is learned unless activate.lua activates it within its reward wait) or '0', and
--       how its rewards aggregate: 'earliest' or 'sum' (see reward.lua)
-- Returns {'ok'}, {'exists', stored answer JSON} (same event id again), or {'missing'}.
if redis.call('EXISTS', KEYS[1]) == 0 then
  return {'missing'}
end
local epoch = redis.call('HGET', KEYS[1], 'epoch')
local stored = redis.call('HMGET', KEYS[2], 'decision', 'epoch')
if stored[1] and stored[2] == epoch then
  return {'exists', stored[1]}
end
if stored[1] then  -- an event of a deleted or reset incarnation: never answered again
  redis.call('DEL', KEYS[2])
end
local deadline = now_ms() + tonumber(ARGV[4])
local state = 'pending'
if ARGV[9] == '1' then state = 'inactive' end
local entry = redis.call('XADD', KEYS[4], 'MAXLEN', '~', ARGV[8], '*', 'type', 'decision',
  'data', ARGV[7])
redis.call('HSET', KEYS[2], 'arm', ARGV[2], 'deadline', deadline, 'epoch', epoch, 'state', state,
  'decision', ARGV[6], 'aggregation', ARGV[10], 'entry', entry)
redis.call('PEXPIRE', KEYS[2], ARGV[5])
if state == 'pending' then
  redis.call('ZADD', KEYS[3], deadline, ARGV[1])
  redis.call('HSET', KEYS[6], ARGV[1], pending_value(ARGV[2], nil, nil, ARGV[3]))
else  -- kept on the event until an activation makes it pending
  redis.call('HSET', KEYS[2], 'x', ARGV[3])
end
redis.call('HINCRBY', KEYS[5], 'decisions', 1)
redis.call('HINCRBY', KEYS[5], 'decisions:' .. ARGV[2], 1)
return {'ok'}
