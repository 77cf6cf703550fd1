-- Activate a decision made with deferred activation (Personalizer's Activate): from now on its
-- reward is awaited. Its reward wait started at the decision, as Personalizer's does, so an
-- activation after the wait is late and changes nothing; activating an active event neither.
-- KEYS: model, event, pending, counters, pending data
-- ARGV: event_id
-- Returns 'activated', 'active' (it was already), 'late', 'unknown', or 'missing' (no policy).
if redis.call('EXISTS', KEYS[1]) == 0 then
  return 'missing'
end
local event = redis.call('HMGET', KEYS[2], 'state', 'epoch', 'deadline', 'arm', 'x')
if not event[1] or event[2] ~= redis.call('HGET', KEYS[1], 'epoch') then
  return 'unknown'
end
if event[1] ~= 'inactive' then
  return 'active'
end
if now_ms() > tonumber(event[3]) then
  return 'late'
end
redis.call('HSET', KEYS[2], 'state', 'pending')
redis.call('HDEL', KEYS[2], 'x')
redis.call('ZADD', KEYS[3], event[3], ARGV[1])
redis.call('HSET', KEYS[5], ARGV[1], pending_value(event[4], nil, nil, event[5]))
redis.call('HINCRBY', KEYS[4], 'activated', 1)
return 'activated'
