-- Join a reward to its decision and learn it at most once, only within the reward wait.
-- KEYS: model, event, pending, log, counters, pending data, pending sums
-- ARGV: event_id, reward (a JSON number), log cap, event_id as a JSON string
-- The event's aggregation, fixed when it was decided: 'earliest' (the first reward is learned at
-- once, later ones are duplicates) or 'sum' (every reward within the wait is added up, in
-- float64 as sdm_core would, in the pending sums; expire.lua learns the sum at the deadline).
-- Returns {status, version, arm} with status accepted | duplicate | late | inactive (a deferred
-- decision not activated: ignored), or {'unknown'}, {'missing'}.
if redis.call('EXISTS', KEYS[1]) == 0 then
  return {'missing'}
end
local event = redis.call('HMGET', KEYS[2], 'state', 'deadline', 'epoch', 'arm', 'aggregation')
local summed = event[5] == 'sum'
if not event[1] or event[3] ~= redis.call('HGET', KEYS[1], 'epoch') then
  redis.call('HINCRBY', KEYS[5], 'unknown', 1)  -- never decided, expired, or before a reset
  return {'unknown'}
end
local now = now_ms()
local status
if event[1] == 'inactive' then
  status = 'inactive'
elseif event[1] == 'rewarded' then
  status = 'duplicate'
elseif event[1] == 'defaulted' or now > tonumber(event[2]) then
  status = 'late'
elseif summed then
  status = 'accepted'
  local total = tonumber(redis.call('HGET', KEYS[7], ARGV[1]) or '0') + tonumber(ARGV[2])
  redis.call('HSET', KEYS[7], ARGV[1], string.format('%.17g', total))  -- reads back exactly
else
  status = 'accepted'
  local arm, _, _, x = pending_entry(KEYS[6], KEYS[7], KEYS[2], ARGV[1], event[3])
  learn(KEYS[1], arm, tonumber(ARGV[2]), x)
  redis.call('HSET', KEYS[2], 'state', 'rewarded', 'reward', ARGV[2])
  redis.call('ZREM', KEYS[3], ARGV[1])
  redis.call('HDEL', KEYS[6], ARGV[1])
end
redis.call('HINCRBY', KEYS[5], status, 1)
local logged = status
if summed and status == 'accepted' then logged = 'received' end  -- learned at the deadline
if logged ~= 'accepted' then  -- not learned (or not yet): counted on the event for the export
  redis.call('HINCRBY', KEYS[2], logged .. '_rewards', 1)
end
log_outcome(KEYS[4], ARGV[3], ARGV[4], ARGV[2], logged, now)
return {status, redis.call('HGET', KEYS[1], 'version'), event[4]}
