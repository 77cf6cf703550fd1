"""The dashboard in a real headless Chromium against a real ``sdm serve`` with API keys, while
simulated visitors decide and reward: the key is asked for and never put in a URL, the policy
list and a policy's page show what the API reports (the numbers equal ``stats``, the charts the
series), the charts move without a reload, an evaluation run from the form appears with its
intervals, the event log downloads, /docs and /redoc render offline, and a load-test report
opens as HTML. Screenshots are saved in ``test-artifacts/dashboard/`` (see ``artifacts``).
"""

from __future__ import annotations

import os
import shutil
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from loadtests.html_report import write_html
from loadtests.report import build_report, write_report
from loadtests.tally import ClientView
from tests.browser import chromium, loaded_resources, require_chromium, wait_for
from tests.e2e.test_loadtest import bandit_tally, write_locust_csvs
from tests.servers import REPO, Service, running, wait_until

pytestmark = pytest.mark.slow

ADMIN, CLIENT = "adm-0c6b2f9e-d41a57", "cli-8e4d17a2-b95c30"
ARMS = ["spring-sale", "new-arrivals", "bestsellers"]
MEANS = [0.3, 0.6, 0.45]
BANDIT, SESSIONS = f"home-{uuid.uuid4().hex[:6]}", f"visit-{uuid.uuid4().hex[:6]}"
N_STATES = 4


class Traffic:
    """Simulated visitors in a thread: bandit decisions rewarded Bernoulli(MEANS[arm]) (10% never,
    so they are defaulted after the 2 s wait; 5% after it, so late), and Q-learning sessions of
    up to three steps. Bounded: it stops by itself after ``limit`` seconds."""

    def __init__(self, url: str, limit: float = 240.0) -> None:
        self.url, self.limit = url, limit
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.decisions = 0
        self.errors: list[str] = []

    def run(self) -> None:
        rng = np.random.default_rng(3)
        late: list[tuple[float, str, float]] = []
        deadline = time.monotonic() + self.limit
        headers = {"X-API-Key": CLIENT}
        with httpx.Client(base_url=self.url, headers=headers, timeout=10) as client:
            i = 0
            while not self.stop.is_set() and time.monotonic() < deadline:
                try:
                    self.bandit_step(client, rng, i, late)
                    if i % 4 == 0:
                        self.session(client, rng, i)
                    while late and late[0][0] <= time.monotonic():
                        _, event_id, value = late.pop(0)
                        client.post(
                            f"/v1/policies/{BANDIT}/rewards",
                            json={"event_id": event_id, "reward": value},
                        )
                except httpx.HTTPError as error:
                    self.errors.append(repr(error))
                i += 1

    def bandit_step(
        self, client: httpx.Client, rng: np.random.Generator, i: int, late: list[Any]
    ) -> None:
        decision = client.post(f"/v1/policies/{BANDIT}/decide", json={}).json()
        self.decisions += 1
        value = float(rng.random() < MEANS[ARMS.index(decision["arm"])])
        fate = rng.random()
        if fate < 0.10:
            return
        if fate < 0.15:
            late.append((time.monotonic() + 2.5, decision["event_id"], value))
            return
        client.post(
            f"/v1/policies/{BANDIT}/rewards",
            json={"event_id": decision["event_id"], "reward": value},
        )

    def session(self, client: httpx.Client, rng: np.random.Generator, i: int) -> None:
        state, session = 0, f"s{i}-{uuid.uuid4().hex[:6]}"
        for step in range(3):
            decision = client.post(
                f"/v1/policies/{SESSIONS}/decide", json={"session_id": session, "state": state}
            ).json()
            arm = ARMS.index(decision["arm"])
            done = step == 2 or rng.random() < 0.3
            body: dict[str, Any] = {"event_id": decision["event_id"], "reward": float(arm == 1)}
            if done:
                body["done"] = True
            else:
                state = int(rng.integers(1, N_STATES))
                body["next_state"] = state
            client.post(f"/v1/policies/{SESSIONS}/rewards", json=body)
            if done:
                return


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    require_chromium()
    env = {
        "SDM_API_KEYS": f"admin:{ADMIN},client:{CLIENT}",
        "SDM_PUBLIC_DOCS": "true",
        "SDM_TIMESERIES_INTERVAL_SECONDS": "0.25",
        "SDM_TIMESERIES_BUCKET_SECONDS": "2",
    }
    server = Service(tmp_path_factory.mktemp("dashboard-browser"), env=env)
    with running(server):
        with httpx.Client(base_url=server.url, headers={"X-API-Key": ADMIN}) as client:
            bandit = {"name": BANDIT, "algorithm": "ucb", "arms": ARMS, "exploration": 0.2}
            sessions = {
                "name": SESSIONS,
                "algorithm": "qlearning",
                "arms": ARMS,
                "n_states": N_STATES,
                "exploration": 0.3,
            }
            for body in (bandit, sessions):
                response = client.post("/v1/policies", json={**body, "reward_wait_seconds": 2})
                assert response.status_code == 201, response.text
        yield server


@pytest.fixture(scope="module")
def traffic(service: Service) -> Iterator[Traffic]:
    running_traffic = Traffic(service.url)
    running_traffic.thread.start()
    wait_until(lambda: running_traffic.decisions >= 150, 90, "150 decisions of traffic")
    yield running_traffic
    running_traffic.stop.set()
    running_traffic.thread.join(15)


@pytest.fixture(scope="module")
def artifacts() -> Path:
    """Where the screenshots go: ``test-artifacts/dashboard/`` of the checkout (or
    ``$SDM_TEST_ARTIFACTS/dashboard``), emptied first, kept after the run for CI to collect."""
    root = Path(os.environ.get("SDM_TEST_ARTIFACTS") or REPO / "test-artifacts")
    path = root / "dashboard"
    shutil.rmtree(path, ignore_errors=True)
    path.mkdir(parents=True)
    print(f"\nscreenshots in {path}")
    return path


@pytest.fixture(scope="module")
def downloads(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("downloads")


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory, downloads: Path) -> Iterator[Any]:
    with chromium(tmp_path_factory.mktemp("chromium-profile"), downloads=downloads) as driver:
        yield driver


def by_css(driver: Any, selector: str) -> list[Any]:
    found: list[Any] = driver.find_elements("css selector", selector)
    return found


def text_of(driver: Any, selector: str) -> str:
    elements = by_css(driver, selector)
    return str(elements[0].text) if elements else ""


def number(text: str) -> float:
    return float(text.replace(",", ""))


def table_cells(driver: Any, rows: str, key: str) -> dict[str, dict[str, str]]:
    """The text of every cell with a ``data-field`` or ``data-arm`` of each row, read at once
    (the page redraws its tables at each refresh)."""
    cells: dict[str, dict[str, str]] = driver.execute_script(
        """
        const out = {};
        for (const row of document.querySelectorAll(arguments[0])) {
          const cells = {};
          for (const cell of row.querySelectorAll("[data-field], [data-arm]")) {
            cells[cell.dataset.field || cell.dataset.arm] = cell.textContent;
          }
          out[row.getAttribute(arguments[1])] = cells;
        }
        return out;
        """,
        rows,
        key,
    )
    return cells


def enter_key(driver: Any, key: str) -> None:
    wait_for(driver, lambda d: by_css(d, "#key-input")[0].is_displayed(), what="the key form")
    field = by_css(driver, "#key-input")[0]
    field.clear()
    field.send_keys(key)
    by_css(driver, "#key-entry button")[0].click()


def stats_of(service: Service, name: str) -> dict[str, Any]:
    with httpx.Client(base_url=service.url, headers={"X-API-Key": CLIENT}) as client:
        stats: dict[str, Any] = client.get(f"/v1/policies/{name}/stats").json()
        return stats


def assert_only_the_service(driver: Any, service: Service, *secrets: str) -> None:
    """Every request the page made went to the service, and no key was in any URL."""
    urls = loaded_resources(driver)
    assert urls
    for url in urls:
        assert url.startswith(service.url + "/"), url
        for secret in secrets:
            assert secret not in url


def test_a_key_is_asked_for_and_the_list_shows_the_policies(
    service: Service, traffic: Traffic, browser: Any, artifacts: Path
) -> None:
    browser.get(f"{service.url}/ui/?poll=1000")
    wait_for(browser, lambda d: by_css(d, "#key-input")[0].is_displayed(), what="the key form")
    assert by_css(browser, "#policies") == []  # nothing shown without a key
    enter_key(browser, "not-the-key-0123456789")
    wait_for(browser, lambda d: "not valid" in text_of(d, "#key-error"), what="a refusal")
    enter_key(browser, CLIENT)
    rows = wait_for(browser, lambda d: len(by_css(d, "#policies tr[data-policy]")) >= 2 and True)
    assert rows
    names = {row.get_attribute("data-policy") for row in by_css(browser, "#policies tr")}
    assert {BANDIT, SESSIONS} <= names
    row = by_css(browser, f'#policies tr[data-policy="{BANDIT}"]')[0]
    assert "ucb" in row.text and "3: spring-sale, new-arrivals, bestsellers" in row.text
    assert number(row.find_element("css selector", '[data-field="decisions"]').text) > 0
    browser.save_screenshot(str(artifacts / "policies.png"))
    assert_only_the_service(browser, service, CLIENT)
    assert browser.execute_script("return sessionStorage.getItem('sdm.apiKey')") == CLIENT
    # The page's Content-Security-Policy stops it sending anything to another address (here an
    # IP address, which no host-resolver rule blocks): the browser refuses before connecting.
    refused = browser.execute_async_script(
        """
        const done = arguments[arguments.length - 1];
        document.addEventListener("securitypolicyviolation",
          (e) => done([e.effectiveDirective, e.blockedURI]), { once: true });
        fetch("http://192.0.2.7/collect", { method: "POST", body: "x" }).catch(() => {});
        """
    )
    assert refused == ["connect-src", "http://192.0.2.7/collect"]


def test_the_charts_update_while_traffic_runs_without_a_reload(
    service: Service, traffic: Traffic, browser: Any, artifacts: Path
) -> None:
    browser.get(f"{service.url}/ui/?poll=1000#/policy/{BANDIT}")
    wait_for(browser, lambda d: d.execute_script("return !!window.sdm.state.charts.traffic"))
    browser.execute_script("window.__probe = 42")
    loaded = browser.execute_script("return window.sdm.loadedAt")

    def traffic_chart() -> tuple[float, float]:
        data = browser.execute_script("return window.sdm.state.charts.traffic.data")
        return data[0][-1] if data[0] else 0.0, sum(v or 0 for v in data[1])

    first_t, first_sum = traffic_chart()
    first_decisions = number(text_of(browser, '[data-stat="decisions"]'))
    wait_for(browser, lambda d: traffic_chart()[0] > first_t + 0.5, 15, "the chart to move")
    wait_for(
        browser,
        lambda d: number(text_of(d, '[data-stat="decisions"]')) > first_decisions,
        15,
        "the decisions tile to move",
    )
    assert traffic_chart()[1] != first_sum
    assert browser.execute_script("return window.__probe") == 42  # the same page: no reload
    assert browser.execute_script("return window.sdm.loadedAt") == loaded
    assert len(by_css(browser, "#chart-traffic canvas")) == 1
    assert len(by_css(browser, "#chart-means canvas")) == 1
    browser.save_screenshot(str(artifacts / "policy-live.png"))


def test_the_numbers_on_the_page_equal_the_stats_and_the_charts_the_series(
    service: Service, traffic: Traffic, browser: Any, artifacts: Path
) -> None:
    traffic.stop.set()
    traffic.thread.join(15)
    assert not traffic.errors
    time.sleep(3)  # let every late reward and default land (reward wait 2 s)
    stats = stats_of(service, BANDIT)
    wait_until(lambda: stats_of(service, BANDIT) == stats, 10, "stats to settle")
    stats = stats_of(service, BANDIT)
    assert stats["rewards"]["late"] > 0 and stats["rewards"]["defaulted"] > 0
    browser.get(f"{service.url}/ui/?poll=1000#/policy/{BANDIT}")

    def tiles() -> dict[str, float]:
        texts: dict[str, str] = browser.execute_script(
            "return Object.fromEntries([...document.querySelectorAll('[data-stat]')]"
            ".map(e => [e.dataset.stat, e.textContent]))"
        )
        return {key: number(text) for key, text in texts.items() if text not in ("", "\u2013")}

    expected = {
        "decisions": stats["decisions"],
        "pending": stats["pending"],
        "model_version": stats["model_version"],
        **{key: stats["rewards"][key] for key in ("accepted", "late", "defaulted")},
        **{key: stats["rewards"][key] for key in ("duplicate", "unknown")},
    }
    wait_for(browser, lambda d: {k: tiles().get(k) for k in expected} == expected, 15, "tiles")
    arms = table_cells(browser, "#arms tr[data-arm]", "data-arm")
    for arm, figures in stats["arms"].items():
        cell = arms[arm]
        assert number(cell["decisions"]) == figures["decisions"]
        assert number(cell["n"]) == figures["n"]
        assert number(cell["reward_sum"]) == figures["reward_sum"]
        assert cell["mean"] == f"{figures['reward_sum'] / figures['n']:.3f}"
    # The charts hold the series the API reports, once the sampler has caught up.
    with httpx.Client(base_url=service.url, headers={"X-API-Key": CLIENT}) as client:

        def settled() -> list[dict[str, Any]] | None:
            points: list[dict[str, Any]] = client.get(f"/v1/policies/{BANDIT}/series").json()[
                "points"
            ]
            return points if sum(p["decisions"] for p in points) == stats["decisions"] else None

        wait_until(settled, 10, "the series to reach the stats")
        points = settled()
    assert points is not None

    def chart_matches(driver: Any) -> bool:
        data = driver.execute_script("return window.sdm.state.charts.traffic.data")
        decisions = [p["per_minute"]["decisions"] for p in points]
        return bool(data[0] == [p["t"] for p in points] and data[1] == pytest.approx(decisions))

    wait_for(browser, chart_matches, 15, "the chart to show the series")
    means = browser.execute_script("return window.sdm.state.charts.means.data")
    last = points[-1]["arms"]
    for k in range(len(ARMS)):  # mean, high, low per arm
        assert means[1 + 3 * k][-1] == pytest.approx(last["mean"][k])
        assert means[2 + 3 * k][-1] == pytest.approx(last["high"][k])
        assert means[3 + 3 * k][-1] == pytest.approx(last["low"][k])
    browser.save_screenshot(str(artifacts / "policy.png"))


def test_qlearning_shows_greedy_actions_and_q_values_by_state(
    service: Service, traffic: Traffic, browser: Any, artifacts: Path
) -> None:
    traffic.stop.set()
    traffic.thread.join(15)
    stats = stats_of(service, SESSIONS)
    assert stats["states"] and stats["sessions"]["done"] > 0
    browser.get(f"{service.url}/ui/?poll=1000#/policy/{SESSIONS}")
    wait_for(browser, lambda d: len(by_css(d, "#states tr[data-state]")) == len(stats["states"]))
    states = table_cells(browser, "#states tr[data-state]", "data-state")
    for state, figures in stats["states"].items():
        assert states[state]["greedy"] == figures["greedy"]
        for arm, q in figures["q"].items():
            assert states[state][arm] == f"{q:.3f}"
    counts = text_of(browser, "#session-counts")
    sessions = stats["sessions"]
    assert f"{sessions['started']} started, {sessions['done']} done" in counts
    with httpx.Client(base_url=service.url, headers={"X-API-Key": CLIENT}) as client:

        def settled() -> list[dict[str, Any]] | None:
            series = client.get(f"/v1/policies/{SESSIONS}/series").json()
            points: list[dict[str, Any]] = series["points"]
            started = sum(p["sessions"] for p in points)
            return points if started == sessions["started"] else None

        wait_until(settled, 10, "the sessions series to reach the stats")
        points = settled()
    assert points is not None and sum(p["sessions_done"] for p in points) == sessions["done"]

    def charts_match(driver: Any) -> bool:
        charts = driver.execute_script(
            "const c = window.sdm.state.charts;"
            "return c.sessions && c.returns && [c.sessions.data, c.returns.data]"
        )
        if not charts:
            return False
        started, returns = charts
        return bool(
            started[1] == pytest.approx([60 * p["sessions"] / p["seconds"] for p in points])
            and returns[1] == [p["return_per_session"] for p in points]
        )

    wait_for(browser, charts_match, 15, "the session charts to show the series")
    browser.save_screenshot(str(artifacts / "qlearning.png"))


def test_an_evaluation_run_from_the_page_appears_with_its_intervals(
    service: Service, traffic: Traffic, browser: Any, artifacts: Path
) -> None:
    traffic.stop.set()
    browser.get(f"{service.url}/ui/#/policy/{BANDIT}")
    status = wait_for(browser, lambda d: text_of(d, "#eval-status"), what="the evaluation panel")
    assert "admin key" in status  # a client key may look, not evaluate
    assert not by_css(browser, "#eval-run")[0].is_enabled()
    by_css(browser, "#download-log")[0].click()  # nor read the log
    wait_for(browser, lambda d: "needs an admin key" in text_of(d, "#download-status"))
    by_css(browser, "#forget-key")[0].click()
    enter_key(browser, ADMIN)
    wait_for(browser, lambda d: by_css(d, "#eval-run") and by_css(d, "#eval-run")[0].is_enabled())
    by_css(browser, "#eval-candidates")[0].send_keys("ucb\nepsilon_greedy:epsilon=0.1")
    bootstrap = by_css(browser, "#eval-bootstrap")[0]
    bootstrap.clear()
    bootstrap.send_keys("50")
    by_css(browser, "#eval-fixed option[value='new-arrivals']")[0].click()
    by_css(browser, "#eval-run")[0].click()
    wait_for(browser, lambda d: "done" in text_of(d, "#eval-status"), 90, "the evaluation")
    with httpx.Client(base_url=service.url, headers={"X-API-Key": ADMIN}) as client:
        record = client.get(f"/v1/policies/{BANDIT}/evaluations").json()[0]
    rows = by_css(browser, "#eval-chart g.row")
    labels = [row.get_attribute("data-label") for row in rows]
    assert labels[0] == "logging policy"
    assert set(labels[1:]) == {
        "ucb",
        "epsilon_greedy:epsilon=0.1",
        "uniform",
        "always new-arrivals",
    }
    estimator = by_css(browser, "#eval-estimator")[0].get_attribute("value")
    assert estimator == "snips"
    expected = {c["label"]: c["estimates"][estimator]["normal_ci"] for c in record["candidates"]}
    expected["logging policy"] = record["logging"]["normal_ci"]
    for row in rows:
        low, high = float(row.get_attribute("data-low")), float(row.get_attribute("data-high"))
        assert [low, high] == pytest.approx(expected[row.get_attribute("data-label")])
        assert low <= float(row.get_attribute("data-value")) <= high
        whisker = row.find_element("css selector", "line.whisker")
        assert float(whisker.get_attribute("x2")) > float(whisker.get_attribute("x1"))
    assert len(by_css(browser, "#eval-chart line.bootstrap")) == 4  # the logging row has none
    browser.save_screenshot(str(artifacts / "evaluation.png"))
    assert_only_the_service(browser, service, ADMIN, CLIENT)


def test_the_event_log_downloads_with_the_key(
    service: Service, traffic: Traffic, browser: Any, downloads: Path
) -> None:
    traffic.stop.set()
    browser.get(f"{service.url}/ui/#/policy/{BANDIT}")
    if not browser.execute_script("return sessionStorage.getItem('sdm.apiKey')"):
        enter_key(browser, ADMIN)
    link = wait_for(browser, lambda d: by_css(d, "#download-log"))[0]
    assert ADMIN not in (link.get_attribute("href") or "")
    link.click()
    wait_for(browser, lambda d: "bytes" in text_of(d, "#download-status"), 30, "the download")
    files: list[Path] = []

    def downloaded() -> bool:
        files[:] = list(downloads.glob(f"{BANDIT}-events*.jsonl"))
        return bool(files)

    wait_until(downloaded, 20, "the downloaded event log")
    lines = files[0].read_text().splitlines()
    assert len(lines) == stats_of(service, BANDIT)["decisions"]


def test_docs_and_redoc_render_offline(service: Service, browser: Any, artifacts: Path) -> None:
    spec = httpx.get(f"{service.url}/openapi.json").json()
    operations = sum(
        1
        for item in spec["paths"].values()
        for method in item
        if method in ("get", "post", "put", "patch", "delete")
    )
    browser.get(f"{service.url}/docs")
    wait_for(browser, lambda d: len(by_css(d, ".opblock")) == operations, 30, "Swagger UI")
    assert "sdm decision service" in text_of(browser, ".title")
    browser.save_screenshot(str(artifacts / "docs.png"))
    assert_only_the_service(browser, service)
    browser.get(f"{service.url}/redoc")
    wait_for(
        browser,
        lambda d: len(by_css(d, "[data-section-id^='operation/']")) == operations,
        30,
        "ReDoc",
    )
    browser.save_screenshot(str(artifacts / "redoc.png"))
    assert_only_the_service(browser, service)


def test_a_loadtest_report_opens_as_html_with_its_tables_and_plots(
    tmp_path: Path, browser: Any, artifacts: Path
) -> None:
    write_locust_csvs(tmp_path)
    tally, stats = bandit_tally()
    clients = ClientView({"linucb": tally}, processes=1, killed=0)
    run = {
        "started_at": "now",
        "target": "a test",
        "users": 5,
        "spawn_rate": 5,
        "duration": 2.0,
        "locust_processes": 1,
        "cpus": 2,
        "policies": {"linucb": "lt-linucb"},
        "reward_wait": 5.0,
    }
    cpu = {"window_seconds": 2.0, "requests": 190, "components": {}, "busiest": None}
    report = build_report(run, tmp_path, clients, {"linucb": stats}, cpu, [], {})
    write_report(report, clients, tmp_path)
    page = write_html(tmp_path)
    markdown = (tmp_path / "report.md").read_text()
    browser.get(page.as_uri())
    assert text_of(browser, "h1") == "sdm load test: PASS"
    tables = by_css(browser, "table")
    assert len(tables) == markdown.count("| --- |")
    first = [
        cell.text
        for cell in tables[0]
        .find_elements("css selector", "tbody tr")[0]
        .find_elements("css selector", "td")
    ]
    assert first[:4] == ["decide linucb", "100", "0", "1"]
    failures = [line for line in markdown.splitlines() if line.startswith("- ")]
    assert failures and len(by_css(browser, "ul li")) == len(failures)
    assert by_css(browser, "tbody tr td strong")[0].text == "total"  # bold, not marked failed
    images = by_css(browser, "img")
    assert {img.get_attribute("alt") for img in images} == {"latency", "regret"}
    wait_for(
        browser,
        lambda d: all(d.execute_script("return arguments[0].naturalWidth", i) > 0 for i in images),
        what="the plots",
    )
    browser.save_screenshot(str(artifacts / "loadtest-report.png"))
