-- Hold the sweeper lock: one process at a time applies the default rewards of every policy.
-- KEYS: the lock
-- ARGV: this process's token, how long the lock lasts without renewal (ms)
-- Returns 1 if this process holds the lock now (taken or renewed), 0 if another one does.
local holder = redis.call('GET', KEYS[1])
if holder == ARGV[1] then
  redis.call('PEXPIRE', KEYS[1], ARGV[2])
  return 1
end
if holder then
  return 0
end
redis.call('SET', KEYS[1], ARGV[1], 'PX', ARGV[2])
return 1
