-- Create a policy with its initial model, or do nothing if the name is taken.
-- KEYS: config, model, counters
-- ARGV: config JSON, kind, K, d, epoch token, packed zeros (K), packed initial A_k, packed b_k
-- Returns 1 if created, 0 if a policy of that name exists.
if redis.call('EXISTS', KEYS[1]) == 1 then
  return 0
end
redis.call('SET', KEYS[1], ARGV[1])
redis.call('DEL', KEYS[2], KEYS[3])
redis.call('HSET', KEYS[2], 'version', 0, 'epoch', ARGV[5], 'kind', ARGV[2], 'K', ARGV[3],
  'd', ARGV[4], 'n', ARGV[6], 's', ARGV[6])
if ARGV[2] == 'linucb' then
  for arm = 0, tonumber(ARGV[3]) - 1 do
    redis.call('HSET', KEYS[2], 'A:' .. arm, ARGV[7], 'b:' .. arm, ARGV[8])
  end
end
return 1
