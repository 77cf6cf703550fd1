// sdm dashboard: one page reading the service's JSON API (same origin only, see the page's
// Content-Security-Policy). The API key, when the service has keys, is kept in this tab's
// sessionStorage and sent as the X-API-Key header; it never goes into a URL.
"use strict";

(function () {
  const KEY_STORAGE = "sdm.apiKey";
  const POLL_MS = Number(new URLSearchParams(location.search).get("poll") || 3000);
  const COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2",
    "#7f7f7f", "#bcbd22", "#17becf"];
  const state = { key: sessionStorage.getItem(KEY_STORAGE), timer: null, charts: {}, polls: 0,
    route: null, evaluations: [], shownEvaluation: 0 };
  // For tests and the curious: the charts, how many refreshes ran, the page's start time.
  window.sdm = { state: state, loadedAt: Date.now() };

  // -- small helpers --------------------------------------------------------------------------

  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [name, value] of Object.entries(attrs || {})) {
      if (value === null || value === undefined || value === false) continue;
      if (name === "text") node.textContent = value;
      else if (name.startsWith("on")) node.addEventListener(name.slice(2), value);
      else node.setAttribute(name, value === true ? "" : value);
    }
    for (const child of children.flat()) {
      if (child === null || child === undefined) continue;
      node.append(child instanceof Node ? child : document.createTextNode(String(child)));
    }
    return node;
  }

  function svg(tag, attrs, ...children) {
    const node = document.createElementNS("http://www.w3.org/2000/svg", tag);
    for (const [name, value] of Object.entries(attrs || {})) {
      if (name === "text") node.textContent = value;
      else if (value !== null && value !== undefined) node.setAttribute(name, value);
    }
    for (const child of children.flat()) if (child) node.append(child);
    return node;
  }

  function fmt(value, digits) {
    if (value === null || value === undefined || Number.isNaN(value)) return "–";
    if (Number.isInteger(value) && digits === undefined) return value.toLocaleString("en-US");
    return Number(value).toFixed(digits === undefined ? 3 : digits);
  }

  function ago(seconds) {
    if (!seconds) return "never";
    const delta = Math.max(0, Date.now() / 1000 - seconds);
    if (delta < 90) return `${Math.round(delta)} s ago`;
    if (delta < 5400) return `${Math.round(delta / 60)} min ago`;
    if (delta < 172800) return `${Math.round(delta / 3600)} h ago`;
    return new Date(seconds * 1000).toISOString().slice(0, 16).replace("T", " ");
  }

  class ApiError extends Error {
    constructor(status, problem) {
      super((problem && (problem.detail || problem.title)) || `HTTP ${status}`);
      this.status = status;
    }
  }

  async function api(path, options) {
    const headers = { Accept: "application/json" };
    if (state.key) headers["X-API-Key"] = state.key;
    if (options && options.body) headers["Content-Type"] = "application/json";
    const response = await fetch(path, { ...options, headers, credentials: "omit",
      cache: "no-store" });
    if (!response.ok) {
      let problem = null;
      try { problem = await response.json(); } catch (error) { /* not JSON */ }
      if (response.status === 401) askForKey(state.key ? "that key is not valid here" : "");
      throw new ApiError(response.status, problem);
    }
    return response;
  }

  async function json(path, options) {
    return (await api(path, options)).json();
  }

  const encode = encodeURIComponent;

  // -- the key --------------------------------------------------------------------------------

  function askForKey(message) {
    clearTimeout(state.timer);
    document.getElementById("key-form").hidden = false;
    document.getElementById("view").replaceChildren();
    document.getElementById("key-error").textContent = message || "";
    document.getElementById("key-input").focus();
    showKeyStatus();
  }

  function showKeyStatus() {
    const status = document.getElementById("key-status");
    status.replaceChildren();
    if (state.key) {
      status.append("key in use", el("button", { type: "button", id: "forget-key",
        onclick: () => { state.key = null; sessionStorage.removeItem(KEY_STORAGE); route(); } },
        "Forget key"));
    }
  }

  document.getElementById("key-entry").addEventListener("submit", (event) => {
    event.preventDefault();
    const input = document.getElementById("key-input");
    state.key = input.value.trim();
    input.value = "";
    sessionStorage.setItem(KEY_STORAGE, state.key);
    document.getElementById("key-form").hidden = true;
    route();
  });

  // -- routing and polling --------------------------------------------------------------------

  function route() {
    clearTimeout(state.timer);
    for (const chart of Object.values(state.charts)) chart.destroy();
    state.charts = {};
    state.evaluations = [];
    state.shownEvaluation = 0;
    state.evaluationsRead = false;
    state.points = [];
    showKeyStatus();
    const match = location.hash.match(/^#\/policy\/(.+)$/);
    state.route = match ? { view: "policy", name: decodeURIComponent(match[1]) }
      : { view: "list" };
    const view = document.getElementById("view");
    view.replaceChildren();
    if (state.route.view === "policy") buildPolicyView(view, state.route.name);
    else buildListView(view);
    refresh();
  }

  async function refresh() {
    clearTimeout(state.timer);
    const current = state.route;
    try {
      if (current.view === "policy") await refreshPolicy(current.name);
      else await refreshList();
      document.getElementById("key-form").hidden = true;
      state.polls += 1;
      document.getElementById("refreshed").textContent =
        `Last refresh ${new Date().toLocaleTimeString()}.`;
    } catch (error) {
      if (error instanceof ApiError && error.status === 401) return; // waiting for a key
      showError(error);
    }
    if (state.route === current) state.timer = setTimeout(refresh, POLL_MS);
  }

  function showError(error) {
    const box = document.getElementById("view-error");
    if (box) box.textContent = `Could not refresh: ${error.message}`;
  }

  window.addEventListener("hashchange", route);

  // -- the list of policies -------------------------------------------------------------------

  const LIST_COLUMNS = [
    ["name", "Policy"], ["algorithm", "Algorithm"], ["arms", "Arms"],
    ["exploration", "Exploration", "num"], ["reward_wait_seconds", "Reward wait (s)", "num"],
    ["decisions", "Decisions", "num"], ["reward_rate", "Reward rate", "num"],
    ["reward_per_decision", "Reward / decision", "num"],
    ["model_version", "Model version", "num"], ["last_activity", "Last activity"],
  ];

  function buildListView(view) {
    view.append(
      el("h1", { text: "Policies" }),
      el("p", { id: "view-error", class: "error" }),
      el("div", { class: "panel" },
        el("table", { id: "policies" },
          el("thead", {}, el("tr", {}, LIST_COLUMNS.map(([, label, cls]) =>
            el("th", { class: cls, text: label })))),
          el("tbody")),
        el("p", { class: "note", text: "Reward rate: share of decisions whose reward came " +
          "within the reward wait. Reward / decision: mean learned reward (defaults included)." })));
  }

  async function refreshList() {
    const policies = await json("/v1/dashboard/policies");
    const body = document.querySelector("#policies tbody");
    if (!body) return;
    if (!policies.length) {
      body.replaceChildren(el("tr", {}, el("td", { colspan: LIST_COLUMNS.length,
        class: "muted", text: "No policies yet: create one with POST /v1/policies." })));
      return;
    }
    body.replaceChildren(...policies.map((p) => el("tr", { "data-policy": p.name },
      el("td", {}, el("a", { href: `#/policy/${encode(p.name)}`, text: p.name })),
      el("td", { text: p.algorithm }),
      el("td", { title: p.arms.join(", "), text: `${p.arms.length}: ${p.arms.slice(0, 4)
        .join(", ")}${p.arms.length > 4 ? ", …" : ""}` }),
      el("td", { class: "num", text: fmt(p.exploration, 2) }),
      el("td", { class: "num", text: fmt(p.reward_wait_seconds, 0) }),
      el("td", { class: "num", "data-field": "decisions", text: fmt(p.decisions) }),
      el("td", { class: "num", "data-field": "reward_rate", text: fmt(p.reward_rate, 3) }),
      el("td", { class: "num", "data-field": "reward_per_decision",
        text: fmt(p.reward_per_decision, 3) }),
      el("td", { class: "num", "data-field": "model_version", text: fmt(p.model_version) }),
      el("td", { text: ago(p.last_activity) }))));
  }

  // -- one policy -----------------------------------------------------------------------------

  const TILES = [
    ["decisions", "Decisions"], ["pending", "Pending"], ["accepted", "Accepted"],
    ["late", "Late"], ["defaulted", "Defaulted"], ["duplicate", "Duplicate"],
    ["unknown", "Unknown"], ["model_version", "Model version"],
    ["reward_per_decision", "Reward / decision"],
  ];

  function buildPolicyView(view, name) {
    view.append(
      el("h1", {}, "Policy ", el("span", { id: "policy-name", text: name })),
      el("p", { id: "policy-config", class: "muted" }),
      el("p", { id: "view-error", class: "error" }),
      el("div", { class: "tiles", id: "tiles" }, TILES.map(([key, label]) =>
        el("div", { class: "tile" }, el("div", { class: "label", text: label }),
          el("div", { class: "value", "data-stat": key, text: "–" })))),
      el("div", { class: "grid" },
        chartPanel("traffic", "Decisions and reward outcomes per minute"),
        chartPanel("reward", "Reward per learned decision, per bucket"),
        chartPanel("share", "Share of decisions by arm"),
        chartPanel("means", "Learned mean reward by arm, with 95% interval")),
      el("div", { class: "panel", id: "sessions-panel", hidden: true },
        el("h2", { text: "Sessions" }),
        el("div", { class: "grid" },
          el("div", {}, el("div", { class: "chart", id: "chart-sessions" })),
          el("div", {}, el("div", { class: "chart", id: "chart-returns" }))),
        el("h2", { text: "Greedy action and Q-values by state" }),
        el("table", { class: "states", id: "states" })),
      el("div", { class: "panel" }, el("h2", { text: "Arms" }),
        el("table", { id: "arms" }),
        el("p", { class: "note", text: "n and reward sum count learned rewards (accepted " +
          "and defaulted); the interval is a 95% batch-means interval from the time series." })),
      evaluationPanel(name),
      el("div", { class: "panel" }, el("h2", { text: "Event log" }),
        el("p", {}, el("a", { id: "download-log", href: `/v1/policies/${encode(name)}/events`,
          download: `${name}-events.jsonl`, onclick: (event) => downloadLog(event, name) },
          "Download the event log (JSON lines)"),
          el("span", { id: "download-status", class: "muted" })),
        el("p", { class: "note", text: "Every decision joined with its reward, as " +
          "GET /v1/policies/{name}/events exports it (admin key)." })));
  }

  function chartPanel(id, title) {
    return el("div", { class: "panel" }, el("h2", { text: title }),
      el("div", { class: "chart", id: `chart-${id}` }),
      el("div", { class: "legend", id: `legend-${id}` }));
  }

  async function refreshPolicy(name) {
    const path = `/v1/policies/${encode(name)}`;
    // The series whole once, then from the last bucket shown on (it is redrawn as it fills).
    const last = state.points.length ? state.points[state.points.length - 1].bucket : null;
    const [policy, stats, series] = await Promise.all([json(path), json(`${path}/stats`),
      json(`${path}/series${last === null ? "" : `?since=${last}`}`)]);
    if (state.route.name !== name) return;
    const from = series.points.length ? series.points[0].bucket : Infinity;
    series.points = [...state.points.filter((p) => p.bucket < from), ...series.points];
    state.points = series.points;
    showPolicy(policy, stats, series);
    drawSeries(policy, series);
    if (!state.evaluationsRead) {
      state.evaluationsRead = true;
      readEvaluations(name);
    }
  }

  function showPolicy(policy, stats, series) {
    const settings = [`${policy.algorithm}`, `${policy.arms.length} arms`,
      `exploration ${policy.exploration}`, `reward wait ${policy.reward_wait_seconds} s`,
      `default reward ${policy.default_reward}`];
    if (policy.context_dim) settings.push(`context_dim ${policy.context_dim}`);
    if (policy.n_states) settings.push(`${policy.n_states} states`);
    settings.push(`buckets of ${series.bucket_seconds} s`);
    document.getElementById("policy-config").textContent = settings.join(" · ");
    const arms = Object.entries(stats.arms);
    const learned = arms.reduce((sum, [, a]) => sum + a.n, 0);
    const rewardSum = arms.reduce((sum, [, a]) => sum + a.reward_sum, 0);
    const values = { ...stats.rewards, decisions: stats.decisions, pending: stats.pending,
      model_version: stats.model_version,
      reward_per_decision: learned > 0 ? rewardSum / learned : null };
    for (const node of document.querySelectorAll("[data-stat]")) {
      const value = values[node.dataset.stat];
      node.textContent = node.dataset.stat === "reward_per_decision" ? fmt(value, 3)
        : fmt(value ?? 0);
    }
    const last = series.points.length ? series.points[series.points.length - 1].arms : null;
    const table = document.getElementById("arms");
    table.replaceChildren(
      el("thead", {}, el("tr", {}, ["Arm", "Decisions", "Share", "n", "Reward sum",
        "Mean", "95% interval"].map((h, i) => el("th", { class: i ? "num" : null, text: h })))),
      el("tbody", {}, arms.map(([arm, a], k) => el("tr", { "data-arm": arm },
        el("td", { text: arm }),
        el("td", { class: "num", "data-field": "decisions", text: fmt(a.decisions) }),
        el("td", { class: "num", text: stats.decisions ?
          fmt(a.decisions / stats.decisions, 3) : "–" }),
        el("td", { class: "num", "data-field": "n", text: fmt(a.n, 0) }),
        el("td", { class: "num", "data-field": "reward_sum", text: String(a.reward_sum) }),
        el("td", { class: "num", "data-field": "mean", text: a.n ? fmt(a.reward_sum / a.n, 3)
          : "–" }),
        el("td", { class: "num", text: last && last.low[k] !== null ?
          `${fmt(last.low[k], 3)} – ${fmt(last.high[k], 3)}` : "–" })))));
    if (stats.sessions) showSessions(policy, stats);
  }

  function showSessions(policy, stats) {
    document.getElementById("sessions-panel").hidden = false;
    const table = document.getElementById("states");
    const s = stats.sessions;
    table.replaceChildren(
      el("caption", { class: "muted", id: "session-counts",
        text: `sessions: ${s.started} started, ${s.done} done, ${s.abandoned} abandoned` }),
      el("thead", {}, el("tr", {}, el("th", { text: "State" }), el("th", { text: "Greedy" }),
        policy.arms.map((arm) => el("th", { class: "num", text: `Q(${arm})` })),
        el("th", { class: "num", text: "Visits" }))),
      el("tbody", {}, Object.entries(stats.states || {}).map(([id, st]) =>
        el("tr", { "data-state": id }, el("td", { text: id }),
          el("td", { class: "greedy", "data-field": "greedy", text: st.greedy }),
          policy.arms.map((arm) => el("td", { class: `num q${arm === st.greedy ? " greedy" : ""}`,
            "data-arm": arm, text: fmt(st.q[arm], 3) })),
          el("td", { class: "num", text: fmt(Object.values(st.visits)
            .reduce((x, y) => x + y, 0), 0) })))));
  }

  // -- charts (uPlot) -------------------------------------------------------------------------

  function chart(id, series, data, extra) {
    const existing = state.charts[id];
    if (existing && existing.series.length === series.length + 1) {
      existing.setData(data);
      return existing;
    }
    if (existing) existing.destroy();
    const host = document.getElementById(`chart-${id}`);
    if (!host) return null;
    const width = Math.max(320, host.clientWidth || 560);
    const options = { width, height: 220, series: [{}, ...series],
      scales: { x: { time: true } }, legend: { live: false },
      axes: [{}, { size: 56 }], ...extra };
    const created = new uPlot(options, data, host);
    state.charts[id] = created;
    return created;
  }

  function line(label, color, more) {
    return { label, stroke: color, width: 2, spanGaps: true, points: { size: 4 }, ...more };
  }

  function drawSeries(policy, series) {
    const points = series.points;
    const t = points.map((p) => p.t);
    const column = (f) => points.map(f);
    chart("traffic", [line("decisions", COLORS[0]), line("accepted", COLORS[2]),
      line("late", COLORS[3]), line("defaulted", COLORS[1])],
    [t, column((p) => p.per_minute.decisions), column((p) => p.per_minute.accepted),
      column((p) => p.per_minute.late), column((p) => p.per_minute.defaulted)]);
    chart("reward", [line("reward / decision", COLORS[4])],
      [t, column((p) => p.reward_per_decision)]);
    const arms = series.arms;
    const withArms = points.length === 0 || points.every((p) => p.arms);
    if (withArms) {
      chart("share", arms.map((arm, k) => line(arm, COLORS[k % COLORS.length])),
        [t, ...arms.map((_, k) => column((p) => p.arms ? p.arms.share[k] : null))]);
      const meanSeries = [];
      const meanData = [t];
      const bands = [];
      arms.forEach((arm, k) => {
        const color = COLORS[k % COLORS.length];
        meanSeries.push(line(arm, color),
          { label: `${arm} high`, stroke: color, width: 1, dash: [4, 4], spanGaps: true },
          { label: `${arm} low`, stroke: color, width: 1, dash: [4, 4], spanGaps: true });
        meanData.push(column((p) => p.arms ? p.arms.mean[k] : null),
          column((p) => p.arms ? p.arms.high[k] : null),
          column((p) => p.arms ? p.arms.low[k] : null));
        bands.push({ series: [3 * k + 2, 3 * k + 3], fill: `${color}22` });
      });
      const fresh = !state.charts.means;
      const means = chart("means", meanSeries, meanData, { bands, legend: { show: false } });
      if (fresh && means) {
        document.getElementById("legend-means").replaceChildren(...arms.map((arm, k) =>
          el("span", { class: "swatch", style: `--color: ${COLORS[k % COLORS.length]}` }, arm)),
        el("span", { class: "muted", text: "dashed: 95% interval" }));
      }
    }
    if (policy.n_states) {
      chart("sessions", [line("sessions started / min", COLORS[0]),
        line("done / min", COLORS[2]), line("abandoned / min", COLORS[1])],
      [t, column((p) => 60 * p.sessions / p.seconds), column((p) => 60 * p.sessions_done / p.seconds),
        column((p) => 60 * p.sessions_abandoned / p.seconds)]);
      chart("returns", [line("reward per ended session", COLORS[4])],
        [t, column((p) => p.return_per_session)]);
    }
  }

  // -- offline evaluations --------------------------------------------------------------------

  function evaluationPanel(name) {
    return el("div", { class: "panel", id: "evaluations" },
      el("h2", { text: "Offline evaluation: candidates against the logging policy and baselines" }),
      el("form", { class: "evaluate", id: "evaluate-form",
        onsubmit: (event) => runEvaluation(event, name) },
        el("label", { for: "eval-candidates", text: "Candidates" }),
        el("div", {}, el("textarea", { id: "eval-candidates", name: "candidates",
          placeholder: "one per line: a spec (linucb:alpha=0.5,label=lin) or a JSON config" }),
        el("div", { class: "note", text: "Each is estimated on this policy's log with a " +
          "uniform policy, one that always shows the fixed arm, and the logging policy itself." })),
        el("label", { for: "eval-fixed", text: "Fixed arm" }),
        el("select", { id: "eval-fixed", name: "fixed_arm" },
          el("option", { value: "", text: "the most decided" })),
        el("label", { for: "eval-estimators", text: "Estimators" }),
        el("input", { id: "eval-estimators", name: "estimators",
          placeholder: "comma-separated; empty: all that apply" }),
        el("label", { for: "eval-bootstrap", text: "Bootstrap" }),
        el("input", { id: "eval-bootstrap", name: "bootstrap", type: "number", min: 0,
          max: 2000, value: 100 }),
        el("span"),
        el("div", {}, el("button", { type: "submit", id: "eval-run" }, "Run evaluation"),
          " ", el("span", { id: "eval-status", class: "muted" }))),
      el("div", { id: "eval-result" }));
  }

  async function readEvaluations(name) {
    const status = document.getElementById("eval-status");
    try {
      const policy = await json(`/v1/policies/${encode(name)}`);
      const select = document.getElementById("eval-fixed");
      for (const arm of policy.arms) select.append(el("option", { value: arm, text: arm }));
      state.evaluations = await json(`/v1/policies/${encode(name)}/evaluations`);
      showEvaluation();
    } catch (error) {
      if (error instanceof ApiError && error.status === 403) {
        status.textContent = "Evaluations and the event log need an admin key.";
        document.getElementById("eval-run").disabled = true;
      } else if (status) status.textContent = error.message;
    }
  }

  async function runEvaluation(event, name) {
    event.preventDefault();
    const lines = document.getElementById("eval-candidates").value.split("\n")
      .map((s) => s.trim()).filter(Boolean);
    let candidates;
    try {
      candidates = lines.map((s) => (s.startsWith("{") ? JSON.parse(s) : s));
    } catch (error) {
      document.getElementById("eval-status").textContent = `a candidate is not JSON: ${error}`;
      return;
    }
    const estimators = document.getElementById("eval-estimators").value.split(",")
      .map((s) => s.trim()).filter(Boolean);
    const body = { candidates, bootstrap: Number(document.getElementById("eval-bootstrap").value) };
    if (estimators.length) body.estimators = estimators;
    const fixed = document.getElementById("eval-fixed").value;
    if (fixed) body.fixed_arm = fixed;
    const button = document.getElementById("eval-run");
    const status = document.getElementById("eval-status");
    button.disabled = true;
    status.textContent = "running…";
    try {
      const record = await json(`/v1/policies/${encode(name)}/evaluations`,
        { method: "POST", body: JSON.stringify(body) });
      state.evaluations = [record, ...state.evaluations];
      state.shownEvaluation = 0;
      status.textContent = `done: ${record.events} rewarded decisions evaluated`;
      showEvaluation();
    } catch (error) {
      status.textContent = `failed: ${error.message}`;
    } finally {
      button.disabled = false;
    }
  }

  const PREFERRED = ["snips", "dr", "ips", "dm", "replay", "wpdis", "pddr", "pdis"];

  function showEvaluation() {
    const box = document.getElementById("eval-result");
    if (!box) return;
    box.replaceChildren();
    if (!state.evaluations.length) {
      box.append(el("p", { class: "muted", text: "No evaluation yet." }));
      return;
    }
    const record = state.evaluations[state.shownEvaluation];
    const estimators = [...new Set(record.candidates.flatMap((c) => Object.keys(c.estimates)))];
    const chosen = state.estimator && estimators.includes(state.estimator) ? state.estimator
      : PREFERRED.find((e) => estimators.includes(e)) || estimators[0];
    const picker = el("select", { id: "eval-estimator", onchange: (event) => {
      state.estimator = event.target.value; showEvaluation(); } },
    estimators.map((e) => el("option", { value: e, text: e, selected: e === chosen })));
    const history = el("select", { id: "eval-history", onchange: (event) => {
      state.shownEvaluation = Number(event.target.value); showEvaluation(); } },
    state.evaluations.map((r, i) => el("option", { value: i, selected: i === state.shownEvaluation,
      text: `${new Date(r.at * 1000).toLocaleString()} · ${r.events} events` })));
    const rows = [];
    if (record.logging) rows.push({ label: "logging policy", kind: "logging",
      value: record.logging.value, ci: record.logging.normal_ci, boot: null, n: record.logging.n });
    for (const c of record.candidates) {
      const e = c.estimates[chosen];
      if (!e) continue;
      rows.push({ label: c.label, kind: record.baselines.includes(c.label) ? "baseline"
        : "candidate", value: e.value, ci: e.normal_ci, boot: e.bootstrap_ci, n: e.n,
      ess: e.effective_sample_size, warnings: e.warnings });
    }
    box.append(el("p", {}, "Evaluation ", history, " estimator ", picker),
      intervalChart(rows),
      el("table", { id: "eval-table" },
        el("thead", {}, el("tr", {}, ["Policy", "Kind", "Value", "95% interval",
          "Bootstrap 95%", "n", "ESS"].map((h, i) => el("th", { class: i > 1 ? "num" : null,
          text: h })))),
        el("tbody", {}, rows.map((r) => el("tr", { "data-label": r.label },
          el("td", { text: r.label }), el("td", { text: r.kind }),
          el("td", { class: "num", "data-field": "value", text: fmt(r.value, 3) }),
          el("td", { class: "num", "data-field": "ci", text: r.ci ?
            `${fmt(r.ci[0], 3)} – ${fmt(r.ci[1], 3)}` : "–" }),
          el("td", { class: "num", text: r.boot ? `${fmt(r.boot[0], 3)} – ${fmt(r.boot[1], 3)}` : "–" }),
          el("td", { class: "num", text: fmt(r.n) }),
          el("td", { class: "num", text: r.ess === undefined ? "–" : fmt(r.ess, 1) }))))),
      el("p", { class: "note", text: record.logging ? "The logging policy's value is its mean " +
        "learned reward on the same log (per ended session for sessions)." : "" }));
  }

  function intervalChart(rows) {
    const width = 720;
    const rowHeight = 28;
    const left = 220;
    const right = 30;
    const height = rows.length * rowHeight + 36;
    const numbers = rows.flatMap((r) => [r.value, ...(r.ci || []), ...(r.boot || [])])
      .filter((v) => v !== null && v !== undefined && Number.isFinite(v));
    let lo = Math.min(...numbers);
    let hi = Math.max(...numbers);
    if (!(hi > lo)) { lo -= 0.5; hi += 0.5; }
    const pad = (hi - lo) * 0.05;
    lo -= pad; hi += pad;
    const x = (v) => left + (width - left - right) * (v - lo) / (hi - lo);
    const ticks = Array.from({ length: 5 }, (_, i) => lo + (hi - lo) * (i + 0.5) / 5);
    return svg("svg", { class: "intervals", id: "eval-chart", width, height,
      viewBox: `0 0 ${width} ${height}` },
    ticks.map((v) => [svg("line", { class: "axis", x1: x(v), x2: x(v), y1: 4,
      y2: height - 24 }), svg("text", { x: x(v), y: height - 8, "text-anchor": "middle",
      text: fmt(v, 3) })]),
    rows.map((r, i) => {
      const y = 16 + i * rowHeight;
      return svg("g", { class: `row ${r.kind}`, "data-label": r.label, "data-value": r.value,
        "data-low": r.ci ? r.ci[0] : null, "data-high": r.ci ? r.ci[1] : null },
      svg("text", { x: left - 8, y: y + 4, "text-anchor": "end", text: r.label }),
      r.boot && r.boot[0] !== null ? svg("line", { class: "bootstrap", x1: x(r.boot[0]),
        x2: x(r.boot[1]), y1: y, y2: y }) : null,
      r.ci && r.ci[0] !== null ? svg("line", { class: "whisker", x1: x(r.ci[0]),
        x2: x(r.ci[1]), y1: y, y2: y }) : null,
      r.value !== null ? svg("circle", { cx: x(r.value), cy: y, r: 4 }) : null);
    }));
  }

  // -- the event log --------------------------------------------------------------------------

  async function downloadLog(event, name) {
    // A link cannot carry a header: with a key, fetch the log and hand it over as a file.
    if (!state.key) return; // no keys on this service: the plain link streams it
    event.preventDefault();
    const status = document.getElementById("download-status");
    status.textContent = " downloading…";
    try {
      const response = await api(`/v1/policies/${encode(name)}/events`);
      const blob = await response.blob();
      const url = URL.createObjectURL(blob);
      const link = el("a", { href: url, download: `${name}-events.jsonl` });
      document.body.append(link);
      link.click();
      link.remove();
      setTimeout(() => URL.revokeObjectURL(url), 60000);
      status.textContent = ` ${blob.size.toLocaleString("en-US")} bytes`;
    } catch (error) {
      status.textContent = error.status === 403 ? " the event log needs an admin key"
        : ` failed: ${error.message}`;
    }
  }

  route();
})();
