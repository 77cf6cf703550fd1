-- Prepended to every script of this folder when it is loaded (no user input in any source).
-- learn() applies one observed reward to a bandit's additive sufficient statistics, and
-- learn_step() one step (s, a, r, s') to Q-learning's table, exactly as sdm_core does in NumPy
-- (same float64 operations in the same order, so the results are equal):
--   every algorithm: n[arm] += 1, reward_sum[arm] += reward       (sdm_core.bandits.counting)
--   linucb:          A[arm] += x x^T, b[arm] += reward x            (notes §2.2.1, Alg. 3, l. 12-13)
--                    (with a shared model, 'shared_model' = '1': A[0] and b[0] for every arm)
--   qlearning:       Q(s,a) += alpha_t (r + gamma max_a' Q(s',a') - Q(s,a))   (notes §9.2.1, Eq. 42)
-- Arrays are stored as little-endian float64 strings in the policy's model hash, under the
-- library's names: a vector whole ('n'), a matrix by rows ('Q:<s>', 'visits:<s>', 'b:<k>'), a
-- stack of matrices by rows ('A:<k>:<i>') (app/store/redis_store.py, state_fields).

local CHUNK = 200  -- doubles per struct call: fast, and well under the C stack limit
local FORMATS = {}  -- the struct format of n doubles, made once per n

local function doubles_format(n)
  local format = FORMATS[n]
  if not format then
    format = '<' .. string.rep('d', n)
    FORMATS[n] = format
  end
  return format
end

local function unpack_doubles(packed, count)
  if count <= CHUNK then  -- one struct call, its values the table (the end position dropped)
    local values = {struct.unpack(doubles_format(count), packed)}
    values[count + 1] = nil
    return values
  end
  local values, pos, i = {}, 1, 1
  while i <= count do
    local n = math.min(CHUNK, count - i + 1)
    local chunk = {struct.unpack(doubles_format(n), packed, pos)}
    pos = chunk[n + 1]
    for j = 1, n do values[i + j - 1] = chunk[j] end
    i = i + n
  end
  return values
end

local function pack_doubles(values)
  local count = #values
  if count <= CHUNK then
    return struct.pack(doubles_format(count), unpack(values))
  end
  local parts, i = {}, 1
  while i <= count do
    local n = math.min(CHUNK, count - i + 1)
    parts[#parts + 1] = struct.pack(doubles_format(n), unpack(values, i, i + n - 1))
    i = i + n
  end
  return table.concat(parts)
end

local function now_ms()
  local t = redis.call('TIME')
  return tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
end

local function count_reward(model_key, K, arm, reward)
  local counts = redis.call('HMGET', model_key, 'n', 'reward_sum')
  local n, s = unpack_doubles(counts[1], K), unpack_doubles(counts[2], K)
  n[arm + 1] = n[arm + 1] + 1.0
  s[arm + 1] = s[arm + 1] + reward
  redis.call('HSET', model_key, 'n', pack_doubles(n), 'reward_sum', pack_doubles(s))
end

-- A model's A is kept by rows ('A:<model>:<i>'): x x^T changes only the rows and columns where x
-- is not 0, so only those rows are read and written.
local function learn_rows(model_key, model, d, x, nonzero)
  if #nonzero == 0 then return end
  local names = {}
  for k, i in ipairs(nonzero) do names[k] = 'A:' .. model .. ':' .. (i - 1) end
  local rows = redis.call('HMGET', model_key, unpack(names))
  local updates = {}
  for k, i in ipairs(nonzero) do
    local row, xi = unpack_doubles(rows[k], d), x[i]
    for _, j in ipairs(nonzero) do
      row[j] = row[j] + xi * x[j]
    end
    updates[#updates + 1] = names[k]
    updates[#updates + 1] = pack_doubles(row)
  end
  redis.call('HSET', model_key, unpack(updates))
end

local function learn(model_key, arm, reward, x_packed)
  local meta = redis.call('HMGET', model_key, 'kind', 'K', 'd', 'shared_model')
  local kind, K, d = meta[1], tonumber(meta[2]), tonumber(meta[3])
  count_reward(model_key, K, arm, reward)
  if kind == 'linucb' then
    local model = arm
    if meta[4] == '1' then model = 0 end  -- one model shared by every arm
    local x = unpack_doubles(x_packed, d)
    local b = unpack_doubles(redis.call('HGET', model_key, 'b:' .. model), d)
    local nonzero = {}  -- x x^T changes only the rows and columns where x is not 0
    for i = 1, d do
      if x[i] ~= 0 then nonzero[#nonzero + 1] = i end
    end
    for _, i in ipairs(nonzero) do
      b[i] = b[i] + reward * x[i]
    end
    redis.call('HSET', model_key, 'b:' .. model, pack_doubles(b))
    learn_rows(model_key, model, d, x, nonzero)
  end
  return redis.call('HINCRBY', model_key, 'version', 1)
end

-- One Q-learning step; next_state < 0 ends the episode (the target is the reward alone).
-- The step size is alpha / N(s,a)^alpha_decay with N(s,a) counting this update.
local function learn_step(model_key, state, arm, reward, next_state)
  local meta = redis.call('HMGET', model_key, 'K', 'gamma', 'alpha', 'alpha_decay',
    'Q:' .. state, 'visits:' .. state)
  local K = tonumber(meta[1])
  count_reward(model_key, K, arm, reward)
  local q, visits = unpack_doubles(meta[5], K), unpack_doubles(meta[6], K)
  local target = reward
  if next_state >= 0 then
    local q_next = q
    if next_state ~= state then
      q_next = unpack_doubles(redis.call('HGET', model_key, 'Q:' .. next_state), K)
    end
    local best = q_next[1]
    for a = 2, K do
      if q_next[a] > best then best = q_next[a] end
    end
    target = reward + tonumber(meta[2]) * best
  end
  local a = arm + 1
  visits[a] = visits[a] + 1.0
  local step = tonumber(meta[3]) / visits[a] ^ tonumber(meta[4])
  q[a] = q[a] + step * (target - q[a])
  redis.call('HSET', model_key, 'Q:' .. state, pack_doubles(q), 'visits:' .. state,
    pack_doubles(visits))
  return redis.call('HINCRBY', model_key, 'version', 1)
end

-- What a pending decision needs to be learned, kept in the policy's pending data hash until it is
-- (so its default reward is learned even if its event key has expired): '<arm>|<state>|<session
-- key>|<packed x>', state and session key empty for a bandit, x empty but for LinUCB.
local function pending_value(arm, state, session, x)
  return arm .. '|' .. (state or '') .. '|' .. (session or '') .. '|' .. (x or '')
end

-- A pending decision's arm, state, session key, packed x and the sum of its rewards (aggregation
-- 'sum'), or nil if it is not pending. A decision recorded before the pending data existed keeps
-- all of it on its event key (while that lives).
local function pending_entry(data_key, sums_key, event_key, event_id, epoch)
  local value = redis.call('HGET', data_key, event_id)
  local sum = redis.call('HGET', sums_key, event_id)
  if value then
    local a = string.find(value, '|', 1, true)
    local b = string.find(value, '|', a + 1, true)
    local c = string.find(value, '|', b + 1, true)
    return tonumber(string.sub(value, 1, a - 1)), tonumber(string.sub(value, a + 1, b - 1)),
      string.sub(value, b + 1, c - 1), string.sub(value, c + 1), sum
  end
  local event = redis.call('HMGET', event_key, 'state', 'epoch', 'arm', 's', 'session', 'x', 'sum')
  if event[1] == 'pending' and event[2] == epoch then
    return tonumber(event[3]), tonumber(event[4]), event[5], event[6], event[7] or nil
  end
  return nil
end

-- transition: '' for a bandit, else a session step's ',"next_state":<s>' or ',"done":true'.
local function log_outcome(log_key, maxlen, event_id_json, reward_json, status, now, transition)
  redis.call('XADD', log_key, 'MAXLEN', '~', maxlen, '*', 'type', 'reward', 'data',
    '{"event_id":' .. event_id_json .. ',"reward":' .. reward_json .. ',"status":"' .. status
    .. '","timestamp_ms":' .. now .. (transition or '') .. '}')
end

local function transition_json(next_state)
  if next_state < 0 then return ',"done":true' end
  return ',"next_state":' .. next_state
end
