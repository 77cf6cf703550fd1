-- Prepended to every script of this folder when it is loaded (no user input in any source).
-- learn() applies one observed reward to a policy's additive sufficient statistics, exactly as
-- sdm_core does in NumPy (same float64 operations in the same order, so the results are equal):
--   every algorithm: n[arm] += 1, s[arm] += reward                  (sdm_core.bandits.counting)
--   linucb:          A[arm] += x x^T, b[arm] += reward x            (notes §2.2.1, Alg. 3, l. 12-13)
-- Arrays are stored as little-endian float64 strings in the policy's model hash.

local CHUNK = 200  -- doubles per struct call: fast, and well under the C stack limit

local function unpack_doubles(packed, count)
  local values, pos, i = {}, 1, 1
  while i <= count do
    local n = math.min(CHUNK, count - i + 1)
    local chunk = {struct.unpack('<' .. string.rep('d', n), packed, pos)}
    pos = chunk[n + 1]
    for j = 1, n do values[i + j - 1] = chunk[j] end
    i = i + n
  end
  return values
end

local function pack_doubles(values)
  local parts, i, count = {}, 1, #values
  while i <= count do
    local n = math.min(CHUNK, count - i + 1)
    parts[#parts + 1] = struct.pack('<' .. string.rep('d', n), unpack(values, i, i + n - 1))
    i = i + n
  end
  return table.concat(parts)
end

local function now_ms()
  local t = redis.call('TIME')
  return tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
end

local function learn(model_key, arm, reward, x_packed)
  local meta = redis.call('HMGET', model_key, 'kind', 'K', 'd', 'n', 's')
  local kind, K, d = meta[1], tonumber(meta[2]), tonumber(meta[3])
  local n, s = unpack_doubles(meta[4], K), unpack_doubles(meta[5], K)
  n[arm + 1] = n[arm + 1] + 1.0
  s[arm + 1] = s[arm + 1] + reward
  redis.call('HSET', model_key, 'n', pack_doubles(n), 's', pack_doubles(s))
  if kind == 'linucb' then
    local x = unpack_doubles(x_packed, d)
    local A = unpack_doubles(redis.call('HGET', model_key, 'A:' .. arm), d * d)
    local b = unpack_doubles(redis.call('HGET', model_key, 'b:' .. arm), d)
    for i = 1, d do
      local xi, row = x[i], (i - 1) * d
      for j = 1, d do
        A[row + j] = A[row + j] + xi * x[j]
      end
      b[i] = b[i] + reward * xi
    end
    redis.call('HSET', model_key, 'A:' .. arm, pack_doubles(A), 'b:' .. arm, pack_doubles(b))
  end
  return redis.call('HINCRBY', model_key, 'version', 1)
end

local function log_outcome(log_key, maxlen, event_id_json, reward_json, status, now)
  redis.call('XADD', log_key, 'MAXLEN', '~', maxlen, '*', 'type', 'reward', 'data',
    '{"event_id":' .. event_id_json .. ',"reward":' .. reward_json .. ',"status":"' .. status
    .. '","timestamp_ms":' .. now .. '}')
end
