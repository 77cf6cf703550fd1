-- Record one step of a session (Q-learning): the event, its deadline, the session's progress,
-- and the log entry, in one atomic step. A session takes one step at a time: a decision waits
-- for the previous step's reward, starts from the state that reward reported, and none follows
-- the end of the session.
-- KEYS: model, event, pending, log, counters, session, pending data
-- ARGV: event_id, arm index, state, reward wait ms, ttl ms, decision JSON (an object), log cap
-- Returns {'ok', step, decision JSON}, {'exists', stored decision JSON} (same event id again),
-- {'ended', status}, {'awaiting', event id}, {'mismatch', expected state}, or {'missing'}.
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
local session = redis.call('HMGET', KEYS[6], 'status', 'pending', 'expect', 'epoch', 'steps')
local step = 0
if session[1] and session[4] == epoch then
  if session[1] ~= 'open' then
    return {'ended', session[1]}
  end
  if session[2] ~= '' then
    return {'awaiting', session[2]}
  end
  if session[3] ~= ARGV[3] then
    return {'mismatch', session[3]}
  end
  step = tonumber(session[5])
else  -- a new session (or one from before a reset, which starts over)
  redis.call('DEL', KEYS[6])
  redis.call('HINCRBY', KEYS[5], 'sessions', 1)
end
local decision = string.sub(ARGV[6], 1, -2) .. ',"step":' .. step .. '}'
local deadline = now_ms() + tonumber(ARGV[4])
local entry = redis.call('XADD', KEYS[4], 'MAXLEN', '~', ARGV[7], '*', 'type', 'decision',
  'data', decision)
redis.call('HSET', KEYS[2], 'arm', ARGV[2], 's', ARGV[3], 'session', KEYS[6],
  'deadline', deadline, 'epoch', epoch, 'state', 'pending', 'decision', decision, 'entry', entry)
redis.call('PEXPIRE', KEYS[2], ARGV[5])
redis.call('HSET', KEYS[6], 'status', 'open', 'pending', ARGV[1], 'expect', '', 'epoch', epoch,
  'steps', step + 1)
redis.call('HSETNX', KEYS[6], 'return', 0)
redis.call('PEXPIRE', KEYS[6], ARGV[5])
redis.call('ZADD', KEYS[3], deadline, ARGV[1])
redis.call('HSET', KEYS[7], ARGV[1], pending_value(ARGV[2], ARGV[3], KEYS[6], nil))
redis.call('HINCRBY', KEYS[5], 'decisions', 1)
redis.call('HINCRBY', KEYS[5], 'decisions:' .. ARGV[2], 1)
return {'ok', step, decision}
