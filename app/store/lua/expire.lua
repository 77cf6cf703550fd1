-- Learn the default reward for decisions whose reward wait has passed, each exactly once:
-- the event leaves the pending set in the same atomic step that learns it. A decision whose
-- rewards were summed (reward aggregation 'sum') learns their sum instead, logged as accepted. For a session step
-- (Q-learning) the default reward is a terminal step, and the session is closed as abandoned.
-- KEYS: model, pending, log, counters
-- ARGV: event key prefix (same hash tag), default reward (a JSON number), log cap, batch size
-- Returns {defaults applied, events taken off the pending set}.
if redis.call('EXISTS', KEYS[1]) == 0 then
  return {0, 0}
end
local now = now_ms()
local due = redis.call('ZRANGEBYSCORE', KEYS[2], '-inf', now, 'LIMIT', 0, tonumber(ARGV[4]))
local model = redis.call('HMGET', KEYS[1], 'epoch', 'kind')
local epoch, kind = model[1], model[2]
local default = tonumber(ARGV[2])
local applied = 0
for _, event_id in ipairs(due) do
  redis.call('ZREM', KEYS[2], event_id)
  local event_key = ARGV[1] .. event_id
  local event = redis.call('HMGET', event_key, 'state', 'epoch', 'arm', 'x', 's', 'session', 'sum')
  if event[1] == 'pending' and event[2] == epoch and event[7] then
    local total = tonumber(event[7])
    learn(KEYS[1], tonumber(event[3]), total, event[4])
    redis.call('HSET', event_key, 'state', 'rewarded')
    log_outcome(KEYS[3], ARGV[3], cjson.encode(event_id), event[7], 'accepted', now)
  elseif event[1] == 'pending' and event[2] == epoch then
    local transition = ''
    if kind == 'qlearning' then
      learn_step(KEYS[1], tonumber(event[5]), tonumber(event[3]), default, -1)
      redis.call('HSET', event[6], 'status', 'abandoned', 'pending', '')
      redis.call('HINCRBYFLOAT', event[6], 'return', ARGV[2])
      redis.call('HINCRBY', KEYS[4], 'sessions_abandoned', 1)
      transition = transition_json(-1)
    else
      learn(KEYS[1], tonumber(event[3]), default, event[4])
    end
    redis.call('HSET', event_key, 'state', 'defaulted')
    redis.call('HINCRBY', KEYS[4], 'defaulted', 1)
    log_outcome(KEYS[3], ARGV[3], cjson.encode(event_id), ARGV[2], 'defaulted', now, transition)
    applied = applied + 1
  end
end
return {applied, #due}
