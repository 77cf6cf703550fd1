-- Join a step's reward and transition to its decision, and learn it (one Q-learning update)
-- at most once, only within the reward wait. next_state < 0 means the session is done.
-- KEYS: model, event, pending, log, counters, pending data
-- ARGV: event_id, reward (a JSON number), next_state, log cap, event_id as a JSON string
-- Returns {status, version, arm} with status accepted | duplicate (the same reward and
-- transition again) | late, {'conflict', what was reported}, {'unknown'} or {'missing'}.
if redis.call('EXISTS', KEYS[1]) == 0 then
  return {'missing'}
end
local event = redis.call('HMGET', KEYS[2], 'state', 'deadline', 'epoch', 'arm', 's', 'session',
  'reported')
if not event[1] or event[3] ~= redis.call('HGET', KEYS[1], 'epoch') then
  redis.call('HINCRBY', KEYS[5], 'unknown', 1)  -- never decided, expired, or before a reset
  return {'unknown'}
end
local next_state = tonumber(ARGV[3])
local reported = ARGV[2] .. ' ' .. ARGV[3]
local now = now_ms()
local status
if event[1] == 'rewarded' then
  if event[7] ~= reported then
    return {'conflict', event[7]}
  end
  status = 'duplicate'
elseif event[1] == 'defaulted' or now > tonumber(event[2]) then
  status = 'late'
else
  status = 'accepted'
  learn_step(KEYS[1], tonumber(event[5]), tonumber(event[4]), tonumber(ARGV[2]), next_state)
  redis.call('HSET', KEYS[2], 'state', 'rewarded', 'reported', reported)
  redis.call('ZREM', KEYS[3], ARGV[1])
  redis.call('HDEL', KEYS[6], ARGV[1])
  local session = event[6]
  redis.call('HINCRBYFLOAT', session, 'return', ARGV[2])
  if next_state < 0 then
    redis.call('HSET', session, 'status', 'done', 'pending', '')
    redis.call('HINCRBY', KEYS[5], 'sessions_done', 1)
  else
    redis.call('HSET', session, 'pending', '', 'expect', ARGV[3])
  end
end
redis.call('HINCRBY', KEYS[5], status, 1)
if status ~= 'accepted' then  -- not learned: counted on the event for the export
  redis.call('HINCRBY', KEYS[2], status .. '_rewards', 1)
end
log_outcome(KEYS[4], ARGV[4], ARGV[5], ARGV[2], status, now, transition_json(next_state))
return {status, redis.call('HGET', KEYS[1], 'version'), event[4]}
