-- Activate a decision made with deferred activation: from now on it awaits its reward, and its
-- reward wait starts now (Personalizer's Activate). Activating an active event changes nothing.
-- KEYS: model, event, pending, counters
-- ARGV: event_id, reward wait ms, event ttl ms
-- Returns 'activated', 'active' (it was already), 'unknown', or 'missing' (no such policy).
if redis.call('EXISTS', KEYS[1]) == 0 then
  return 'missing'
end
local event = redis.call('HMGET', KEYS[2], 'state', 'epoch')
if not event[1] or event[2] ~= redis.call('HGET', KEYS[1], 'epoch') then
  return 'unknown'
end
if event[1] ~= 'inactive' then
  return 'active'
end
local deadline = now_ms() + tonumber(ARGV[2])
redis.call('HSET', KEYS[2], 'state', 'pending', 'deadline', deadline)
redis.call('PEXPIRE', KEYS[2], ARGV[3])
redis.call('ZADD', KEYS[3], deadline, ARGV[1])
redis.call('HINCRBY', KEYS[4], 'activated', 1)
return 'activated'
