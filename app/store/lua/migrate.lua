-- Bring a model written before its fields took the library's names (sdm 0.1) to the current
-- layout: 's' is 'reward_sum', 'N:<s>' is 'visits:<s>', 'shared' is 'shared_model', and a
-- disjoint LinUCB's 'A:<k>' is kept by rows 'A:<k>:<i>'. Idempotent; each process runs it for
-- every policy at start.
-- KEYS: model
-- Returns 1 if the model was migrated, 0 if it had the current layout already.
if redis.call('HEXISTS', KEYS[1], 's') == 0 then
  return 0
end
local meta = redis.call('HMGET', KEYS[1], 'kind', 'K', 'd', 'shared', 's')
local K, d = tonumber(meta[2]), tonumber(meta[3])
redis.call('HSET', KEYS[1], 'reward_sum', meta[5])
redis.call('HDEL', KEYS[1], 's')
if meta[1] == 'linucb' then
  redis.call('HSET', KEYS[1], 'shared_model', meta[4] or '0')
  redis.call('HDEL', KEYS[1], 'shared')
  for k = 0, K - 1 do
    local A = redis.call('HGET', KEYS[1], 'A:' .. k)
    if A then
      for i = 0, d - 1 do
        redis.call('HSET', KEYS[1], 'A:' .. k .. ':' .. i, string.sub(A, i * d * 8 + 1, (i + 1) * d * 8))
      end
      redis.call('HDEL', KEYS[1], 'A:' .. k)
    end
  end
elseif meta[1] == 'qlearning' then
  for _, field in ipairs(redis.call('HKEYS', KEYS[1])) do
    if string.sub(field, 1, 2) == 'N:' then
      redis.call('HSET', KEYS[1], 'visits:' .. string.sub(field, 3), redis.call('HGET', KEYS[1], field))
      redis.call('HDEL', KEYS[1], field)
    end
  end
end
return 1
