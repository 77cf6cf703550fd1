-- Forget what a policy learned: initial model, a new epoch (rewards for earlier decisions are
-- unknown from now on), no pending decisions, zero counters. The event log is kept.
-- KEYS: model, pending, counters, log
-- ARGV: epoch token, packed zeros (K), packed initial A_k, packed b_k, log cap
-- Returns the new model version, or -1 if the policy does not exist.
if redis.call('EXISTS', KEYS[1]) == 0 then
  return -1
end
local meta = redis.call('HMGET', KEYS[1], 'kind', 'K')
redis.call('HSET', KEYS[1], 'epoch', ARGV[1], 'n', ARGV[2], 's', ARGV[2])
if meta[1] == 'linucb' then
  for arm = 0, tonumber(meta[2]) - 1 do
    redis.call('HSET', KEYS[1], 'A:' .. arm, ARGV[3], 'b:' .. arm, ARGV[4])
  end
end
redis.call('DEL', KEYS[2], KEYS[3])
redis.call('XADD', KEYS[4], 'MAXLEN', '~', ARGV[5], '*', 'type', 'reset', 'data', '{}')
return redis.call('HINCRBY', KEYS[1], 'version', 1)
