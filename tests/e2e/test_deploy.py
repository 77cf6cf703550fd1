"""The docker compose deployment, checked without a Docker engine.

The Dockerfile, ``.dockerignore`` and ``docker-compose.yml`` are parsed and held to what the
service needs; then the image's ``CMD`` and every healthcheck command are run for real, on this
machine, against a redis-server started with the compose file's own Redis command.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any
from urllib.parse import urlparse

import httpx
import pytest
import redis
import yaml  # type: ignore[import-untyped]
from typer.testing import CliRunner

from app.settings import Settings
from loadtests.processes import free_port
from loadtests.runner import LoadtestError, LoadtestOptions, check_options
from sdm_core.cli import app as cli
from tests.servers import REPO, running, wait_until

CONTAINER_PORT = 8000
ADMIN_KEY, CLIENT_KEY = "deploy-admin-key-01", "deploy-client-key-01"
API_KEYS = f"admin:{ADMIN_KEY},client:{CLIENT_KEY}"


# --- Dockerfile ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Instruction:
    name: str  # upper case: FROM, RUN, COPY, ...
    args: str
    stage: str  # the name of the stage it belongs to (FROM ... AS <stage>)


def dockerfile() -> list[Instruction]:
    """The Dockerfile's instructions, continuation lines joined, comments dropped."""
    instructions: list[Instruction] = []
    stage, pending = "", ""
    for raw in (REPO / "Dockerfile").read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        name, _, args = (pending + line).partition(" ")
        pending = ""
        name, args = name.upper(), args.strip()
        if name == "FROM":
            words = args.split()
            stage = words[2] if len(words) == 3 and words[1].lower() == "as" else ""
        instructions.append(Instruction(name, args, stage))
    return instructions


def stage(name: str) -> list[Instruction]:
    found = [instruction for instruction in dockerfile() if instruction.stage == name]
    assert found, f"no stage {name!r} in the Dockerfile"
    return found


def only(instructions: list[Instruction], name: str) -> Instruction:
    found = [instruction for instruction in instructions if instruction.name == name]
    assert len(found) == 1, f"expected one {name}, found {found}"
    return found[0]


def exec_form(args: str) -> list[str]:
    assert args.startswith("["), f"use the exec (JSON) form, not {args!r}"
    words: list[str] = json.loads(args)
    return words


def image_env(stage_name: str) -> dict[str, str]:
    """The variables a stage's ENV lines set (values as written)."""
    env: dict[str, str] = {}
    for instruction in stage(stage_name):
        if instruction.name == "ENV":
            for word in shlex.split(instruction.args):
                key, _, value = word.partition("=")
                env[key] = value
    return env


def api_command() -> list[str]:
    """The API image's CMD: ``sh -c "exec sdm serve ..."``."""
    command = exec_form(only(stage("api"), "CMD").args)
    assert command[:2] == ["sh", "-c"] and len(command) == 3
    return command


def serve_arguments() -> dict[str, str]:
    """The options the CMD gives ``sdm serve``, as written (before the shell expands them)."""
    words = shlex.split(api_command()[2], posix=False)
    assert words[:3] == ["exec", "sdm", "serve"], "exec, so that sdm gets the container's SIGTERM"
    options = words[3:]
    assert len(options) % 2 == 0 and all(flag.startswith("--") for flag in options[::2])
    return {flag: value.strip('"') for flag, value in zip(options[::2], options[1::2], strict=True)}


def image_healthcheck() -> list[str]:
    options, _, command = only(stage("api"), "HEALTHCHECK").args.partition("CMD ")
    assert "--interval" in options and "--timeout" in options
    return exec_form(command.strip())


def test_every_stage_builds_on_python_311_slim() -> None:
    froms = [instruction for instruction in dockerfile() if instruction.name == "FROM"]
    names: set[str] = set()
    for instruction in froms:
        base = instruction.args.split()[0]
        assert base == "python:3.11-slim" or base in names, f"FROM {base}"
        names.add(instruction.stage)
    assert {"api", "loadgen"} <= names
    assert froms[-1].stage == "api", "a plain `docker build .` must give the API image"


def test_the_api_image_runs_as_a_user_exposes_8000_and_checks_its_health() -> None:
    api = stage("api")
    user = only(api, "USER").args
    assert user not in ("root", "0") and not user.startswith("0:")
    created = [i.args for i in stage("base") if i.name == "RUN" and "useradd" in i.args]
    assert len(created) == 1 and created[0].split()[-1] == user, "USER is the one useradd made"
    assert only(api, "EXPOSE").args == str(CONTAINER_PORT)
    assert image_healthcheck()[0] == "python", "the slim image has no curl"
    assert f"127.0.0.1:{CONTAINER_PORT}/healthz" in image_healthcheck()[-1]


def test_the_cmd_serves_on_all_interfaces_with_flags_sdm_serve_accepts() -> None:
    arguments = serve_arguments()
    assert arguments["--host"] == "0.0.0.0"
    assert arguments["--port"] == str(CONTAINER_PORT)
    assert arguments["--workers"] == "$SDM_WORKERS"
    assert arguments["--data-dir"] == "$SDM_DATA_DIR"
    help_text = CliRunner().invoke(cli, ["serve", "--help"]).stdout
    for flag in arguments:
        assert re.search(rf"{flag}\b", help_text), f"`sdm serve` has no {flag}"
    # Both variables have a value in the image, and the data directory belongs to its user.
    env = image_env("api")
    assert env["SDM_WORKERS"].isdigit() and int(env["SDM_WORKERS"]) >= 1
    data_dir, user = env["SDM_DATA_DIR"], only(stage("api"), "USER").args
    runs = " ".join(i.args for i in stage("api") if i.name == "RUN")
    assert f"mkdir -p {data_dir}" in runs and f"chown {user}:{user} {data_dir}" in runs


def test_pip_installs_the_project_without_the_deep_extra() -> None:
    installs = {
        instruction.stage: instruction.args.split("pip install", 1)[1].split()
        for instruction in dockerfile()
        if instruction.name == "RUN" and "pip install" in instruction.args
    }
    assert installs["build"] == ["."]
    assert installs["build-loadtest"] == ['".[loadtest]"']
    assert not any(
        "deep" in " ".join(words) or "torch" in " ".join(words) for words in installs.values()
    )
    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    assert any(requirement.startswith("locust") for requirement in extras["loadtest"])
    # The API image copies the venv of `build`, never the one with Locust in it.
    copies = [i.args for i in stage("api") if i.name == "COPY"]
    assert copies == ["--from=build /opt/venv /opt/venv"]


def test_pip_install_ships_the_lua_scripts_and_every_other_data_file() -> None:
    """``pip install .`` puts only ``.py`` files in the wheel unless pyproject lists the rest:
    without the Lua scripts the image's service fails on its first request."""
    setuptools = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    package_data: dict[str, list[str]] = setuptools.get("package-data", {})
    for top in ("app", "sdm_core"):
        for path in sorted((REPO / top).rglob("*")):
            if not path.is_file() or path.suffix in (".py", ".pyc") or "__pycache__" in path.parts:
                continue
            relative = path.relative_to(REPO)
            shipped = any(
                relative.is_relative_to(Path(*package.split(".")))
                and relative.relative_to(Path(*package.split("."))).match(pattern)
                for package, patterns in package_data.items()
                for pattern in patterns
            )
            assert shipped, f"{relative} is not in [tool.setuptools.package-data] of pyproject.toml"


# --- .dockerignore ------------------------------------------------------------------------


def dockerignore_patterns() -> list[tuple[bool, re.Pattern[str]]]:
    """``(negated, regex)`` per line, with Docker's meaning of ``*``, ``**`` and ``?``."""
    patterns = []
    for raw in (REPO / ".dockerignore").read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        negated = line.startswith("!")
        glob = line.lstrip("!").strip("/")
        regex = ""
        for token in re.findall(r"\*\*/|\*\*|\*|\?|[^*?]+", glob):
            regex += {"**/": "(.*/)?", "**": ".*", "*": "[^/]*", "?": "[^/]"}.get(
                token, re.escape(token).replace(r"\[", "[").replace(r"\]", "]")
            )
        patterns.append((negated, re.compile(regex)))
    return patterns


def in_build_context(relative: str) -> bool:
    """Whether Docker sends ``relative`` to the builder: the last matching line decides, and a
    line matching a parent folder covers what is inside it."""
    parts = relative.split("/")
    prefixes = ["/".join(parts[: n + 1]) for n in range(len(parts))]
    included = True
    for negated, regex in dockerignore_patterns():
        if any(regex.fullmatch(prefix) for prefix in prefixes):
            included = negated
    return included


def test_the_build_context_holds_what_copy_needs_and_nothing_local() -> None:
    sources: list[str] = []
    for instruction in dockerfile():
        if instruction.name == "COPY" and "--from=" not in instruction.args:
            sources += shlex.split(instruction.args)[:-1]
    assert {"pyproject.toml", "README.md", "app", "sdm_core", "loadtests"} <= set(sources)
    for source in sources:
        path = REPO / source
        assert path.exists(), f"COPY {source}: not in the repository"
        files = [p for p in path.rglob("*") if p.is_file()] if path.is_dir() else [path]
        for file in files:
            relative = file.relative_to(REPO).as_posix()
            assert in_build_context(relative) != ("__pycache__" in relative), relative
    for local in (
        ".venv/bin/python",
        ".git/HEAD",
        ".sdm/appendonly.aof",
        "app/.sdm/dump.rdb",
        "sdm_core/__pycache__/cli.cpython-311.pyc",
        "app/main.pyc",
        "tests/e2e/test_deploy.py",
        "benchmarks/results.json",
        "regret.png",
        "sdm.egg-info/PKG-INFO",
        ".mypy_cache/3.11/app",
    ):
        assert not in_build_context(local), f"{local} would be sent to the builder"


# --- docker-compose.yml -------------------------------------------------------------------

VARIABLE = re.compile(
    r"\$(?:(?P<escaped>\$)|\{(?P<name>\w+)(?:(?P<op>:?[-?])(?P<arg>[^}]*))?\}"
    r"|(?P<bare>[A-Za-z_]\w*)|(?P<invalid>))"
)


def interpolate(value: Any, env: Mapping[str, str]) -> Any:
    """Compose's interpolation of every string value: ``${V}``, ``${V:-default}``,
    ``${V-default}``, ``${V:?error}``, ``${V?error}``, ``$V``; ``$$`` is a literal ``$``."""
    if isinstance(value, dict):
        return {key: interpolate(item, env) for key, item in value.items()}
    if isinstance(value, list):
        return [interpolate(item, env) for item in value]
    if not isinstance(value, str):
        return value

    def substitute(match: re.Match[str]) -> str:
        if match["escaped"]:
            return "$"
        if match["invalid"] is not None:
            raise ValueError(f"invalid interpolation in {value!r}")
        name = match["name"] or match["bare"]
        op, arg, current = match["op"], match["arg"], env.get(name)
        missing = current is None or (current == "" and op is not None and op.startswith(":"))
        if op is not None and op.endswith("?") and missing:
            raise ValueError(f"required variable {name} is missing: {arg}")
        if op is not None and op.endswith("-") and missing:
            return str(arg)
        return current or ""

    return VARIABLE.sub(substitute, value)


def compose(env: Mapping[str, str] | None = None) -> dict[str, Any]:
    document = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    project: dict[str, Any] = interpolate(document, {"SDM_API_KEYS": API_KEYS, **(env or {})})
    return project


def service(name: str, env: Mapping[str, str] | None = None) -> dict[str, Any]:
    services: dict[str, dict[str, Any]] = compose(env)["services"]
    return services[name]


def run_healthcheck(test: list[str], env: Mapping[str, str] | None = None) -> int:
    """Run a compose ``healthcheck.test`` here; its exit status, as Docker would read it."""
    kind, *command = test
    if kind == "CMD-SHELL":
        command = ["sh", "-c", *command]
    assert kind in ("CMD", "CMD-SHELL"), test
    return subprocess.run(command, env=env, capture_output=True, timeout=10).returncode


def on_port(words: list[str], port: int) -> list[str]:
    """A command for the container's port 8000, aimed at ``port`` on this machine."""
    moved = [word.replace(f"127.0.0.1:{CONTAINER_PORT}", f"127.0.0.1:{port}") for word in words]
    assert moved != words, f"{words} does not address 127.0.0.1:{CONTAINER_PORT}"
    return moved


def test_the_services_and_what_each_is_built_from() -> None:
    services = compose()["services"]
    assert set(services) == {"redis", "api", "proxy", "loadgen"}
    assert services["redis"]["image"].startswith("redis:7")
    stages = {i.stage for i in dockerfile() if i.name == "FROM"}
    for name, target in (("api", "api"), ("loadgen", "loadgen")):
        assert services[name]["build"] == {"context": ".", "target": target}
        assert target in stages


def test_redis_keeps_an_append_only_file_on_a_named_volume_and_publishes_nothing() -> None:
    project, redis_service = compose(), service("redis")
    command = redis_service["command"]
    assert command[0] == "redis-server"
    assert command[command.index("--appendonly") + 1] == "yes"
    volume, _, target = redis_service["volumes"][0].partition(":")
    assert target == "/data" and volume in project["volumes"]
    assert "ports" not in redis_service


def test_the_api_keys_must_be_set_by_the_operator() -> None:
    document = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    assert document["services"]["api"]["environment"]["SDM_API_KEYS"].startswith("${SDM_API_KEYS:?")
    for unset in ({}, {"SDM_API_KEYS": ""}):
        with pytest.raises(ValueError, match="SDM_API_KEYS"):
            interpolate(document, unset)
    assert service("api")["environment"]["SDM_API_KEYS"] == API_KEYS
    # Nothing else is required: `docker compose up` needs no load-test variable.
    assert interpolate(document, {"SDM_API_KEYS": API_KEYS})["services"]["loadgen"]


def test_every_api_variable_is_a_setting_and_every_setting_can_be_set() -> None:
    settings = {f"SDM_{field.upper()}" for field in Settings.model_fields}
    environment: dict[str, str | None] = service("api")["environment"]
    # SDM_WORKERS is read by the image's CMD. The image fixes SDM_DATA_DIR, and the compose
    # Redis is one node, never a cluster; any other new setting belongs in api.environment.
    assert set(environment) - settings == {"SDM_WORKERS"}
    # sdm serve sets SDM_BIND_HOST from its --host.
    assert settings - set(environment) == {"SDM_DATA_DIR", "SDM_REDIS_CLUSTER", "SDM_BIND_HOST"}
    assert environment["SDM_WORKERS"] == "2"
    assert service("api", {"SDM_WORKERS": "4"})["environment"]["SDM_WORKERS"] == "4"
    url = urlparse(environment["SDM_REDIS_URL"])
    assert (url.scheme, url.hostname, url.port) == ("redis", "redis", 6379)


def test_replicas_scale_behind_the_one_published_port_of_the_proxy() -> None:
    api, proxy = service("api"), service("proxy")
    assert api["deploy"]["replicas"] == "1"
    assert service("api", {"API_REPLICAS": "3"})["deploy"]["replicas"] == "3"
    # A fixed host port or container name would stop a second replica from starting.
    assert "ports" not in api and "container_name" not in api
    assert proxy["ports"] == [f"8000:{CONTAINER_PORT}"]
    assert service("proxy", {"API_PORT": "9000"})["ports"] == [f"9000:{CONTAINER_PORT}"]
    (config,) = proxy["configs"]
    assert config["target"] == "/etc/nginx/conf.d/default.conf"
    nginx = compose()["configs"][config["source"]]["content"]
    assert f"listen {CONTAINER_PORT};" in nginx
    assert f"server api:{CONTAINER_PORT} resolve;" in nginx and "resolver 127.0.0.11" in nginx
    assert "proxy_pass http://sdm_api;" in nginx and "upstream sdm_api {" in nginx
    # nginx's own variables survive interpolation ($$ in the file).
    assert "$host;" in nginx and "$proxy_add_x_forwarded_for;" in nginx


def test_each_service_starts_once_what_it_needs_is_healthy() -> None:
    services = compose()["services"]
    expected = {"api": "redis", "proxy": "api", "loadgen": "proxy"}
    for name, dependency in expected.items():
        assert services[name]["depends_on"] == {dependency: {"condition": "service_healthy"}}
        assert services[dependency]["healthcheck"]["test"]
    assert "depends_on" not in services["redis"]


def loadtest_options(
    monkeypatch: pytest.MonkeyPatch, env: Mapping[str, str] | None = None
) -> LoadtestOptions:
    """What the real ``sdm loadtest`` CLI makes of the loadgen container's command."""
    seen: list[LoadtestOptions] = []

    def record(options: LoadtestOptions, echo: object) -> SimpleNamespace:
        seen.append(options)
        return SimpleNamespace(passed=True)

    monkeypatch.setattr("loadtests.runner.run_loadtest", record)
    loadgen = service("loadgen", env)
    entrypoint = exec_form(only(stage("loadgen"), "ENTRYPOINT").args)
    assert entrypoint[0] == "sdm"
    result = CliRunner().invoke(
        cli, [*entrypoint[1:], *loadgen["command"]], env=loadgen["environment"]
    )
    assert result.exit_code == 0, result.output
    (options,) = seen
    return options


def test_the_load_generator_runs_sdm_loadtest_on_the_proxy_under_the_loadtest_profile(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    services = compose()["services"]
    assert services["loadgen"]["profiles"] == ["loadtest"]
    assert all("profiles" not in s for n, s in services.items() if n != "loadgen")

    options = loadtest_options(monkeypatch, {"SDM_LOADTEST_API_KEY": ADMIN_KEY})
    assert options.host == f"http://proxy:{CONTAINER_PORT}", "through the load balancer"
    assert options.redis_url == services["api"]["environment"]["SDM_REDIS_URL"]
    assert (options.users, options.spawn_rate, options.duration) == (50, 10.0, 60.0)
    assert (options.api_key, options.client_key) == (ADMIN_KEY, "")
    with contextlib.suppress(LoadtestError):  # only for want of locust, not installed here
        check_options(options)

    custom = {"USERS": "200", "SPAWN_RATE": "20", "DURATION": "300"}
    custom |= {"SDM_LOADTEST_API_KEY": ADMIN_KEY, "SDM_LOADTEST_CLIENT_KEY": CLIENT_KEY}
    options = loadtest_options(monkeypatch, custom)
    assert (options.users, options.spawn_rate, options.duration) == (200, 20.0, 300.0)
    assert (options.api_key, options.client_key) == (ADMIN_KEY, CLIENT_KEY)

    # The report lands on the named volume, in a folder the image's user owns.
    volume, _, target = services["loadgen"]["volumes"][0].partition(":")
    assert volume in compose()["volumes"] and str(options.out) == target
    runs = " ".join(i.args for i in stage("loadgen") if i.name == "RUN")
    user = only(stage("loadgen"), "USER").args
    assert f"mkdir -p {target}" in runs and f"chown {user}:{user} {target}" in runs


def test_the_load_generator_image_can_import_loadtests() -> None:
    """loadtests/ is not part of the installed package: the image puts it on PYTHONPATH."""
    loadgen = stage("loadgen")
    workdir = only(loadgen, "WORKDIR").args
    assert image_env("loadgen")["PYTHONPATH"] == workdir
    copies = [shlex.split(i.args) for i in loadgen if i.name == "COPY" and "--from" not in i.args]
    assert copies == [["loadtests", "./loadtests"]]
    assert (REPO / "loadtests" / "runner.py").is_file() and (
        REPO / "loadtests" / "__init__.py"
    ).is_file()


# --- the commands, run for real -----------------------------------------------------------


class ComposeRedis:
    """redis-server with the compose file's command, on a free loopback port."""

    def __init__(self, directory: Path) -> None:
        command = service("redis")["command"]
        binary = shutil.which(command[0])
        if binary is None:
            raise RuntimeError("redis-server is not installed (.ci/run installs it with apt-get)")
        self.port = free_port()
        self.command = [binary, *command[1:], "--port", str(self.port), "--bind", "127.0.0.1"]
        self.command += ["--dir", str(directory)]
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        self.process = subprocess.Popen(self.command, stdout=subprocess.DEVNULL)
        client = redis.Redis(port=self.port)
        wait_until(client.ping, 10, "redis-server")
        client.close()

    def stop(self) -> None:
        if self.process is not None:
            self.process.terminate()
            self.process.wait(10)
            self.process = None

    def healthcheck(self) -> int:
        kind, script = service("redis")["healthcheck"]["test"]
        moved = script.replace("redis-cli", f"redis-cli -p {self.port}")
        assert moved != script
        return run_healthcheck([kind, moved])


@dataclass
class Container:
    """The API image's CMD running here, with the image's and the compose file's environment."""

    process: subprocess.Popen[bytes]
    port: int
    env: dict[str, str]
    log: Path

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"


def container_env(data_dir: Path, redis_url: str | None) -> dict[str, str]:
    environment = {k: v for k, v in service("api")["environment"].items() if v is not None}
    env = {k: v for k, v in os.environ.items() if not k.startswith("SDM_")}
    image = {k: v for k, v in image_env("api").items() if k.startswith("SDM_")}
    env |= image | environment | {"SDM_DATA_DIR": str(data_dir)}
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.pop("SDM_REDIS_URL")
    if redis_url is not None:
        env["SDM_REDIS_URL"] = redis_url
    return env


def start_cmd(env: dict[str, str], port: int, log: Path) -> subprocess.Popen[bytes]:
    shell, flag, script = api_command()
    moved = script.replace(f"--port {CONTAINER_PORT}", f"--port {port}")
    assert moved != script
    with log.open("ab") as output:
        return subprocess.Popen(
            [shell, flag, moved],
            env=env,
            cwd=env["SDM_DATA_DIR"],
            stdout=output,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


def stop_process_group(process: subprocess.Popen[bytes]) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGTERM)
    try:
        process.wait(20)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(5)


@pytest.fixture(scope="module")
def compose_redis(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ComposeRedis]:
    server = ComposeRedis(tmp_path_factory.mktemp("compose-redis"))
    with running(server):
        yield server


@pytest.fixture(scope="module")
def container(
    tmp_path_factory: pytest.TempPathFactory, compose_redis: ComposeRedis
) -> Iterator[Container]:
    data_dir = tmp_path_factory.mktemp("container")
    env = container_env(data_dir, f"redis://127.0.0.1:{compose_redis.port}/0")
    port, log = free_port(), data_dir / "service.log"
    process = start_cmd(env, port, log)
    running = Container(process, port, env, log)

    def ready() -> bool:
        if process.poll() is not None:
            raise RuntimeError(f"the image's CMD exited: {log.read_text()[-2000:]}")
        return httpx.get(f"{running.url}/readyz", timeout=1).status_code == 200

    try:
        wait_until(ready, 60, f"the image's CMD (log: {log})")
        yield running
    finally:
        stop_process_group(process)


def worker_processes(pid: int) -> int:
    """How many uvicorn worker processes ``pid`` has spawned (Linux /proc)."""
    count = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError):
            parent = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            if parent == pid and b"spawn_main" in (stat.parent / "cmdline").read_bytes():
                count += 1
    return count


def test_redis_runs_the_compose_command_with_the_append_only_file_on(
    compose_redis: ComposeRedis,
) -> None:
    client = redis.Redis(port=compose_redis.port)
    assert client.config_get("appendonly") == {"appendonly": "yes"}
    client.close()
    assert compose_redis.healthcheck() == 0


def test_the_cmd_serves_with_the_compose_workers_and_keys(container: Container) -> None:
    assert container.env["SDM_WORKERS"] == "2"
    assert worker_processes(container.process.pid) == 2
    with httpx.Client(base_url=container.url, timeout=10) as client:
        assert client.get("/v1/policies").status_code == 401
        listed = client.get("/v1/policies", headers={"X-API-Key": ADMIN_KEY})
        assert listed.status_code == 200


def test_the_image_and_compose_healthchecks_pass_on_the_running_service(
    container: Container,
) -> None:
    assert (
        run_healthcheck(["CMD", *on_port(image_healthcheck(), container.port)], container.env) == 0
    )
    api_check = on_port(service("api")["healthcheck"]["test"], container.port)
    assert run_healthcheck(api_check, container.env) == 0


def test_readiness_fails_while_redis_is_down_and_liveness_does_not(
    container: Container, compose_redis: ComposeRedis
) -> None:
    liveness = ["CMD", *on_port(image_healthcheck(), container.port)]
    readiness = on_port(service("api")["healthcheck"]["test"], container.port)
    compose_redis.stop()
    try:
        assert compose_redis.healthcheck() != 0
        assert run_healthcheck(readiness, container.env) != 0
        assert run_healthcheck(liveness, container.env) == 0
    finally:
        compose_redis.start()
    wait_until(lambda: run_healthcheck(readiness, container.env) == 0, 20, "readiness again")
    # Nothing answers on a port with no service: the checks can fail.
    nowhere = on_port(service("api")["healthcheck"]["test"], free_port())
    assert run_healthcheck(nowhere, container.env) != 0


def test_the_cmd_refuses_to_start_without_api_keys(tmp_path: Path) -> None:
    env = container_env(tmp_path, redis_url=None)
    del env["SDM_API_KEYS"]
    process = start_cmd(env, free_port(), tmp_path / "service.log")
    try:
        assert process.wait(30) != 0
    finally:
        stop_process_group(process)
    assert "SDM_API_KEYS" in (tmp_path / "service.log").read_text()
