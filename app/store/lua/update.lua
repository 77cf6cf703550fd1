-- Replace an existing policy's settings and move its revision, so every process rereads them.
-- KEYS: config, model
-- ARGV: config JSON
-- Returns 1, or 0 if there is no such policy (and nothing is written).
if redis.call('EXISTS', KEYS[1]) == 0 or redis.call('EXISTS', KEYS[2]) == 0 then
  return 0
end
redis.call('SET', KEYS[1], ARGV[1])
redis.call('HINCRBY', KEYS[2], 'revision', 1)
return 1
