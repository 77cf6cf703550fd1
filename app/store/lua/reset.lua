-- Forget what a policy learned: initial model, a new epoch (rewards for earlier decisions are
-- unknown from now on, and sessions start over), no pending decisions, zero counters. The event
-- log is kept.
-- KEYS: model, pending, counters, log, pending data, pending sums
-- ARGV: epoch token, log cap, then the model's initial fields as name, value pairs
-- Returns the new model version, or -1 if the policy does not exist.
if redis.call('EXISTS', KEYS[1]) == 0 then
  return -1
end
redis.call('HSET', KEYS[1], 'epoch', ARGV[1])
for i = 3, #ARGV, 2 do
  redis.call('HSET', KEYS[1], ARGV[i], ARGV[i + 1])
end
redis.call('DEL', KEYS[2], KEYS[3], KEYS[5], KEYS[6])
redis.call('XADD', KEYS[4], 'MAXLEN', '~', ARGV[2], '*', 'type', 'reset', 'data', '{}')
return redis.call('HINCRBY', KEYS[1], 'version', 1)
