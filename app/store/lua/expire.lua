-- Learn the default reward for decisions whose reward wait has passed, each exactly once: the
-- event leaves the pending set and its pending data in the same atomic step that learns it, from
-- that data alone (its event key may have expired meanwhile). A decision whose rewards were
-- summed (reward aggregation 'sum') learns their sum instead, logged as accepted. For a session
-- step (Q-learning) the default reward is a terminal step, and the session is closed as
-- abandoned.
-- KEYS: model, pending, log, counters, pending data, pending sums
-- ARGV: event key prefix (same hash tag), default reward (a JSON number), log cap, batch size
-- Returns {defaults applied, events taken off the pending set, milliseconds until the next
-- pending decision is due (-1: none is pending)}.
if redis.call('EXISTS', KEYS[1]) == 0 then
  return {0, 0, -1}
end
local now = now_ms()
local due = redis.call('ZRANGEBYSCORE', KEYS[2], '-inf', now, 'LIMIT', 0, tonumber(ARGV[4]))
local model = redis.call('HMGET', KEYS[1], 'kind', 'epoch')
local kind, epoch = model[1], model[2]
local default = tonumber(ARGV[2])
local applied = 0
for _, event_id in ipairs(due) do
  local event_key = ARGV[1] .. event_id
  local arm, state, session, x, summed = pending_entry(KEYS[5], KEYS[6], event_key, event_id, epoch)
  redis.call('ZREM', KEYS[2], event_id)
  redis.call('HDEL', KEYS[5], event_id)
  redis.call('HDEL', KEYS[6], event_id)
  local event_exists = redis.call('EXISTS', event_key) == 1  -- never recreated without a TTL
  if arm and summed then
    learn(KEYS[1], arm, tonumber(summed), x)
    if event_exists then redis.call('HSET', event_key, 'state', 'rewarded', 'reward', summed) end
    log_outcome(KEYS[3], ARGV[3], cjson.encode(event_id), summed, 'accepted', now)
  elseif arm then
    local transition = ''
    if kind == 'qlearning' then
      learn_step(KEYS[1], state, arm, default, -1)
      if redis.call('EXISTS', session) == 1 then
        redis.call('HSET', session, 'status', 'abandoned', 'pending', '')
        redis.call('HINCRBYFLOAT', session, 'return', ARGV[2])
      end
      redis.call('HINCRBY', KEYS[4], 'sessions_abandoned', 1)
      transition = transition_json(-1)
    else
      learn(KEYS[1], arm, default, x)
    end
    if event_exists then
      redis.call('HSET', event_key, 'state', 'defaulted', 'reward', ARGV[2])
    end
    redis.call('HINCRBY', KEYS[4], 'defaulted', 1)
    log_outcome(KEYS[3], ARGV[3], cjson.encode(event_id), ARGV[2], 'defaulted', now, transition)
    applied = applied + 1
  end
end
local next_due = redis.call('ZRANGE', KEYS[2], 0, 0, 'WITHSCORES')[2]
if next_due then next_due = math.max(0, tonumber(next_due) - now) else next_due = -1 end
return {applied, #due, next_due}
