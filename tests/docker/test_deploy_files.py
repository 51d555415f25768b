"""The Docker images, compose file and Kubernetes manifests agree with the repository.

No Docker engine or cluster is available, so nothing here builds or deploys: these checks
catch what would break a build or a rollout (a COPY of a missing path, an extra or a console
script that does not exist, ports or env vars that drifted from the server's).
"""

from __future__ import annotations

import fnmatch
import json
import posixpath
import re
import shlex
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"
K8S = DOCKER / "k8s"
DOCKERFILES = ["Dockerfile.cpu", "Dockerfile.cuda"]
# The server's default ports (grasp-server --port / --metrics-port), stated once here;
# test_deploy_table_states_the_default_ports holds docs/DEPLOY.md to the same numbers.
GRPC_PORT = 50051
METRICS_PORT = 9100
SHIPPED_CHECKPOINTS = ["checkpoints/erf-cpu.pt", "checkpoints/segmenter-cpu.pt"]


# --- a parser for the block-style YAML subset the deploy files use (PyYAML is no dependency)

_KEY = re.compile(r'^([A-Za-z0-9_./-]+):(?:\s+(.*))?$')


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i]
    return line


def _scalar(text: str):
    if text[0] in "{|>&*!?%@`":
        raise ValueError(f"YAML outside the supported subset: {text!r}")
    if text[0] in '"[':
        return json.loads(text)  # double-quoted strings and flow lists, written as JSON
    if text[0] == "'":
        return text[1:-1].replace("''", "'")
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    return {"true": True, "false": False, "null": None, "~": None}.get(text, text)


def _is_item(line: list) -> bool:
    return line[1] == "-" or line[1].startswith("- ")


def _block(lines: list[list], i: int, indent: int):
    if _is_item(lines[i]):
        items = []
        while i < len(lines) and lines[i][0] == indent and _is_item(lines[i]):
            rest = lines[i][1][1:].lstrip()
            if not rest:
                item, i = _block(lines, i + 1, lines[i + 1][0])
            elif _KEY.match(rest):
                # "- key: value" opens a mapping whose keys sit at the column of "key".
                lines[i] = [indent + len(lines[i][1]) - len(rest), rest]
                item, i = _block(lines, i, lines[i][0])
            else:
                item, i = _scalar(rest), i + 1
            items.append(item)
        return items, i
    mapping = {}
    while i < len(lines) and lines[i][0] == indent:
        match = _KEY.match(lines[i][1])
        if not match or match[1] in mapping:
            raise ValueError(f"not a new mapping key: {lines[i][1]!r}")
        i += 1
        if match[2]:
            mapping[match[1]] = _scalar(match[2])
        elif i < len(lines) and (lines[i][0] > indent or (lines[i][0] == indent and _is_item(lines[i]))):
            mapping[match[1]], i = _block(lines, i, lines[i][0])
        else:
            mapping[match[1]] = None
    return mapping, i


def parse_yaml(text: str):
    """Raises on anything outside the subset, so that a file is never silently misread."""
    lines = []
    for raw in text.splitlines():
        line = _strip_comment(raw).rstrip()
        if line.strip():
            if "\t" in line[: len(line) - len(line.lstrip())]:
                raise ValueError("tab indentation")
            lines.append([len(line) - len(line.lstrip()), line.strip()])
    value, end = _block(lines, 0, lines[0][0])
    if end != len(lines):
        raise ValueError(f"cannot parse from {lines[end][1]!r} on")
    return value


def load_yaml(path: Path):
    return parse_yaml(path.read_text())


def test_yaml_subset_parser():
    text = 'a:\n  - name: x  # c\n    port: 1\n  - "q: #"\nb: [1, "y"]\nc:\n- z\nd: None\ne:\n'
    assert parse_yaml(text) == {"a": [{"name": "x", "port": 1}, "q: #"], "b": [1, "y"], "c": ["z"],
                                "d": "None", "e": None}
    for unsupported in ["a: {b: 1}\n", "a: |\n  x\n", "a: 1\n  b: 2\n", "a: 1\na: 2\n", "---\na: 1\n"]:
        with pytest.raises(ValueError):
            parse_yaml(unsupported)


# --- the files


def pyproject() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())


def dockerfile(name: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with line continuations joined and comments dropped."""
    instructions, pending = [], ""
    for raw in (DOCKER / name).read_text().splitlines():
        line = raw.strip()
        if not pending and (not line or line.startswith("#")):
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        keyword, _, args = (pending + line).partition(" ")
        instructions.append((keyword.upper(), args.strip()))
        pending = ""
    return instructions


def final_stage(instructions: list[tuple[str, str]]) -> list[tuple[str, str]]:
    last_from = max(i for i, (keyword, _) in enumerate(instructions) if keyword == "FROM")
    return instructions[last_from:]


def copy_sources(name: str) -> list[str]:
    """Build-context paths of the COPY instructions (not those from another stage)."""
    sources = []
    for keyword, args in dockerfile(name):
        words = shlex.split(args)
        if keyword == "COPY" and not any(w.startswith("--from=") for w in words):
            sources += [w for w in words if not w.startswith("--")][:-1]
    return sources


def pip_installs(name: str) -> list[str]:
    return [args for keyword, args in dockerfile(name) if keyword == "RUN" and "pip install" in args]


def healthcheck_command(args: str) -> list[str]:
    return json.loads(re.search(r"\bCMD\s+(\[.*\])\s*$", args)[1])


def deploy_table() -> dict[str, tuple[str, str]]:
    """docs/DEPLOY.md's configuration table: env var -> (flag, default)."""
    text = (REPO / "docs" / "DEPLOY.md").read_text()
    rows = re.findall(r"^\| `(--[\w-]+)` \| `(GRASPD_\w+)` \| ([^|]+) \|", text, re.MULTILINE)
    return {env: (flag, default.strip()) for flag, env, default in rows}


def drain_seconds(env: dict[str, str]) -> float:
    """How long a deploy file lets the server drain after SIGTERM (shutdown delay + grace):
    its own settings or the documented defaults."""
    def setting(name: str) -> float:
        return float(env.get(name, deploy_table()[name][1].strip("`")))

    return setting("GRASPD_SHUTDOWN_DELAY") + setting("GRASPD_GRACE_SECONDS")


def dockerignored(rel: str) -> bool:
    """Docker's rule: the last pattern matching the path or a parent of it decides."""
    parts = rel.split("/")
    candidates = ["/".join(parts[:n]) for n in range(1, len(parts) + 1)]
    excluded = False
    for raw in (REPO / ".dockerignore").read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        negated = line.startswith("!")
        pattern = posixpath.normpath(line.lstrip("!").lstrip("/"))
        regex = re.escape(pattern).replace(r"\*\*/", "(?:.*/)?").replace(r"\*\*", ".*")
        regex = regex.replace(r"\*", "[^/]*").replace(r"\?", "[^/]")
        if any(re.fullmatch(regex, c) for c in candidates):
            excluded = not negated
    return excluded


def compose_services() -> dict:
    return load_yaml(DOCKER / "compose.yaml")["services"]


def graspd_services() -> dict:
    return {name: s for name, s in compose_services().items() if "build" in s}


def deployment() -> dict:
    return load_yaml(K8S / "deployment.yaml")


def container() -> dict:
    (only,) = deployment()["spec"]["template"]["spec"]["containers"]
    return only


def container_env() -> dict[str, str]:
    return {e["name"]: e["value"] for e in container()["env"]}


def seconds(value) -> int:
    return int(str(value).removesuffix("s"))


# --- Dockerfiles


@pytest.mark.parametrize("name", DOCKERFILES)
def test_copy_sources_exist_and_reach_the_build(name):
    sources = copy_sources(name)
    assert sources
    for src in sources:
        assert list(REPO.glob(src)), f"{name}: COPY {src} does not exist"
        assert not dockerignored(src), f"{name}: COPY {src} is excluded by .dockerignore"


@pytest.mark.parametrize("name", DOCKERFILES)
def test_build_copies_what_pip_install_reads(name):
    project = pyproject()
    copied = set(copy_sources(name))
    package_dirs = project["tool"]["setuptools"]["package-dir"].values()
    needed = {"pyproject.toml", project["project"]["readme"], *package_dirs}
    assert needed <= copied, f"{name} does not copy {sorted(needed - copied)}"


@pytest.mark.parametrize("name", DOCKERFILES)
def test_installed_extras_exist(name):
    extras = [e.strip() for args in pip_installs(name) for group in re.findall(r"\.\[([^\]]+)\]", args)
              for e in group.split(",")]
    assert "server" in extras
    assert set(extras) <= set(pyproject()["project"]["optional-dependencies"])


@pytest.mark.parametrize("name", DOCKERFILES)
def test_entrypoint_and_healthcheck_are_console_scripts(name):
    project = pyproject()
    scripts = project["project"]["scripts"]
    stage = dict(final_stage(dockerfile(name)))
    entrypoint = json.loads(stage["ENTRYPOINT"])
    health = healthcheck_command(stage["HEALTHCHECK"])
    assert entrypoint == ["grasp-server"]
    assert health[:2] == ["grasp-client", "health"]
    for script, package in [("grasp-server", "graspd.server"), ("grasp-client", "graspd.client")]:
        assert script in scripts, f"[project.scripts] has no {script}"
        assert scripts[script].startswith(package + "."), f"{script} should live in {package}"
    assert "graspd.server" in project["tool"]["setuptools"]["packages"]


@pytest.mark.parametrize("name", DOCKERFILES)
def test_dockerfile_ports(name):
    stage = final_stage(dockerfile(name))
    exposed = {int(p) for keyword, args in stage if keyword == "EXPOSE" for p in args.split()}
    assert exposed == {GRPC_PORT, METRICS_PORT}
    health = healthcheck_command(dict(stage)["HEALTHCHECK"])
    assert health[health.index("--server") + 1] == f"localhost:{GRPC_PORT}"


@pytest.mark.parametrize("name", DOCKERFILES)
def test_runs_as_numeric_non_root_user(name):
    # Kubernetes' runAsNonRoot can only verify a numeric USER.
    users = [args for keyword, args in final_stage(dockerfile(name)) if keyword == "USER"]
    assert users and users[-1].isdigit() and int(users[-1]) != 0


@pytest.mark.parametrize("name", DOCKERFILES)
def test_system_deps_come_from_the_shared_script(name):
    text = (DOCKER / name).read_text()
    assert "bash /tmp/system-deps.sh" in text
    listed = re.findall(r"need\+=\(([\w.+-]+)\)", (REPO / "tools" / "system-deps.sh").read_text())
    assert listed
    copied = [pkg for pkg in listed if re.search(rf"\b{re.escape(pkg)}\b", text)]
    assert not copied, f"{name} names packages of tools/system-deps.sh: {copied}"


def test_cpu_image_takes_the_constrained_cpu_torch():
    installs = pip_installs("Dockerfile.cpu")
    assert installs
    for args in installs:
        assert "-c constraints.txt" in args
        assert "--extra-index-url https://download.pytorch.org/whl/cpu" in args
    assert dockerfile("Dockerfile.cpu")[0][1].startswith("python:3.12-slim ")


def test_cuda_image_takes_torch_from_a_cuda_index_at_the_tested_version():
    instructions = dockerfile("Dockerfile.cuda")
    args = dict(a.split("=", 1) for keyword, a in instructions if keyword == "ARG")
    assert args["CUDA_IMAGE"].startswith("nvidia/cuda:")
    assert re.fullmatch(r"https://download\.pytorch\.org/whl/cu\d+", args["TORCH_INDEX"])
    pinned = re.search(r"^torch==(\S+)$", (REPO / "constraints.txt").read_text(), re.MULTILINE)[1]
    assert args["TORCH_VERSION"] == pinned
    installs = pip_installs("Dockerfile.cuda")
    assert "--index-url ${TORCH_INDEX} torch==${TORCH_VERSION}" in installs[0]
    assert not [a for a in installs if "constraints.txt" in a]
    envs = " ".join(a for keyword, a in final_stage(instructions) if keyword == "ENV")
    assert "GRASPD_DEVICE=cuda" in envs.split()


def test_shipped_checkpoints_are_package_data():
    # The images install graspd from a wheel, so the default checkpoints are in them only as
    # package data; an editable install would hide their absence.
    patterns = pyproject()["tool"]["setuptools"].get("package-data", {}).get("graspd.models", [])
    for checkpoint in SHIPPED_CHECKPOINTS:
        assert any(fnmatch.fnmatch(checkpoint, p) for p in patterns), f"{checkpoint} is not package data"


def test_dockerignore_keeps_checkpoints_and_drops_local_state():
    for checkpoint in SHIPPED_CHECKPOINTS:
        assert not dockerignored(f"models/{checkpoint}")
    for local in [".venv/bin/python", ".git/HEAD", "data/train/x.npz", "runs/erf-cpu/last.pt",
                  "reports/novel.json", "models/__pycache__/detector.cpython-312.pyc",
                  "models/checkpoints/budget-480/erf-no-pa-cpu.pt",
                  "models/checkpoints/budget-2240/erf-no-pa-cpu.pt"]:
        assert dockerignored(local), local


# --- compose and Prometheus


def test_compose_builds_the_images_from_the_repo_root():
    services = graspd_services()
    assert {s["build"]["dockerfile"] for s in services.values()} == {f"docker/{n}" for n in DOCKERFILES}
    for service in services.values():
        context = (DOCKER / service["build"]["context"]).resolve()
        assert context == REPO
        assert (context / service["build"]["dockerfile"]).is_file()
    cuda = compose_services()["graspd-cuda"]
    assert cuda["profiles"] == ["cuda"]
    assert cuda["build"]["dockerfile"] == "docker/Dockerfile.cuda"
    (device,) = cuda["deploy"]["resources"]["reservations"]["devices"]
    assert device["driver"] == "nvidia" and "gpu" in device["capabilities"]


def test_compose_healthcheck_is_a_console_script():
    scripts = pyproject()["project"]["scripts"]
    for name, service in graspd_services().items():
        test = service["healthcheck"]["test"]
        assert test[:3] == ["CMD", "grasp-client", "health"], name
        assert "grasp-client" in scripts, "[project.scripts] has no grasp-client"


def test_compose_ports_healthcheck_and_stop_grace():
    for name, service in graspd_services().items():
        container_ports = {int(p.rsplit(":", 1)[1]) for p in service["ports"]}
        assert container_ports == {GRPC_PORT, METRICS_PORT}, name
        test = service["healthcheck"]["test"]
        assert test[test.index("--server") + 1] == f"localhost:{GRPC_PORT}", name
        assert seconds(service["stop_grace_period"]) > drain_seconds(service["environment"]), name
    assert set(graspd_services()["graspd"]["ports"]) == {f"{GRPC_PORT}:{GRPC_PORT}",
                                                        f"{METRICS_PORT}:{METRICS_PORT}"}


def test_prometheus_scrapes_the_metrics_port_of_compose_services():
    services = compose_services()
    (volume,) = services["prometheus"]["volumes"]
    assert (DOCKER / volume.split(":")[0]).resolve() == DOCKER / "prometheus.yml"
    jobs = load_yaml(DOCKER / "prometheus.yml")["scrape_configs"]
    targets = [t for job in jobs for sc in job.get("static_configs", []) for t in sc["targets"]]
    assert f"graspd:{METRICS_PORT}" in targets
    assert all(t.endswith(f":{METRICS_PORT}") and t.split(":")[0] in services for t in targets)
    for job in jobs:
        for sd in job.get("dns_sd_configs", []):
            assert sd["port"] == METRICS_PORT and set(sd["names"]) <= set(services)


# --- Kubernetes


def test_service_is_headless_and_selects_the_deployment():
    service = load_yaml(K8S / "service.yaml")
    deploy = deployment()
    assert service["kind"] == "Service"
    assert service["spec"]["clusterIP"] == "None"
    pod_labels = deploy["spec"]["template"]["metadata"]["labels"]
    assert service["spec"]["selector"].items() <= pod_labels.items()
    assert deploy["spec"]["selector"]["matchLabels"].items() <= pod_labels.items()
    assert service["metadata"]["labels"] == deploy["metadata"]["labels"] == pod_labels
    ports = {p["name"]: p for p in service["spec"]["ports"]}
    assert {n: p["port"] for n, p in ports.items()} == {"grpc": GRPC_PORT, "metrics": METRICS_PORT}
    # No port mapping on a headless Service: clients dial the pod's own port.
    assert all(p["targetPort"] == p["port"] for p in ports.values())
    annotations = service["metadata"]["annotations"]
    assert annotations["prometheus.io/scrape"] == "true"
    assert annotations["prometheus.io/port"] == str(METRICS_PORT)


def test_deployment_ports_and_grpc_probes():
    c = container()
    assert {p["name"]: p["containerPort"] for p in c["ports"]} == {"grpc": GRPC_PORT, "metrics": METRICS_PORT}
    for probe in ["startupProbe", "readinessProbe", "livenessProbe"]:
        assert set(c[probe]) & {"grpc", "httpGet", "tcpSocket", "exec"} == {"grpc"}, probe
        assert c[probe]["grpc"]["port"] == GRPC_PORT, probe
    assert deployment()["spec"]["template"]["spec"]["securityContext"]["runAsNonRoot"] is True
    assert deployment()["spec"]["replicas"] > 1


def test_termination_outlasts_prestop_and_drain():
    pod = deployment()["spec"]["template"]["spec"]
    drain = drain_seconds(container_env())
    command = container()["lifecycle"]["preStop"]["exec"]["command"]
    assert command[0] == "sleep"
    assert pod["terminationGracePeriodSeconds"] > int(command[1]) + drain


def test_token_file_is_mounted_from_a_secret():
    token_file = container_env()["GRASPD_TOKEN_FILE"]
    (mount,) = [m for m in container()["volumeMounts"] if m["mountPath"] == posixpath.dirname(token_file)]
    (volume,) = [v for v in deployment()["spec"]["template"]["spec"]["volumes"] if v["name"] == mount["name"]]
    assert mount["readOnly"] is True
    assert posixpath.basename(token_file) in [item["path"] for item in volume["secret"]["items"]]


def test_container_is_locked_down():
    pod_security = deployment()["spec"]["template"]["spec"]["securityContext"]
    security = container()["securityContext"]
    # A container's own seccompProfile overrides the pod's.
    assert security.get("seccompProfile", pod_security.get("seccompProfile")) == {"type": "RuntimeDefault"}
    assert security["allowPrivilegeEscalation"] is False
    assert security["capabilities"]["drop"] == ["ALL"]
    assert security["readOnlyRootFilesystem"] is True


def test_read_only_root_keeps_a_writable_tmp():
    (mount,) = [m for m in container()["volumeMounts"] if m["mountPath"] == "/tmp"]
    (volume,) = [v for v in deployment()["spec"]["template"]["spec"]["volumes"] if v["name"] == mount["name"]]
    assert not mount.get("readOnly")
    # A mapping: a bare "emptyDir:" is null, a volume without a source, which the API refuses.
    assert isinstance(volume.get("emptyDir"), dict)


def test_disruption_budget_selects_the_pods_and_keeps_some():
    budget = load_yaml(K8S / "pdb.yaml")
    deploy = deployment()
    assert budget["apiVersion"] == "policy/v1" and budget["kind"] == "PodDisruptionBudget"
    pod_labels = deploy["spec"]["template"]["metadata"]["labels"]
    assert budget["spec"]["selector"]["matchLabels"] == pod_labels
    assert budget["metadata"]["labels"] == pod_labels
    # The API takes one of the two; a count, not a percentage, so that the bounds are exact.
    (bound,) = set(budget["spec"]) & {"maxUnavailable", "minAvailable"}
    limit = budget["spec"][bound]
    replicas = deploy["spec"]["replicas"]
    assert isinstance(limit, int)
    # At least one pod stays up, and at least one may go: a budget that allows no eviction
    # blocks every node drain.
    unavailable = limit if bound == "maxUnavailable" else replicas - limit
    assert 1 <= unavailable < replicas


# --- the documented configuration


def test_deploy_table_states_the_default_ports():
    table = deploy_table()
    assert table["GRASPD_PORT"] == ("--port", f"`{GRPC_PORT}`")
    assert table["GRASPD_METRICS_PORT"] == ("--metrics-port", f"`{METRICS_PORT}`")
    for env, (flag, _) in table.items():
        assert env == "GRASPD_" + flag.removeprefix("--").upper().replace("-", "_"), env


def test_env_vars_in_deploy_files_are_documented():
    files = [DOCKER / n for n in DOCKERFILES] + [DOCKER / "compose.yaml", *sorted(K8S.glob("*.yaml"))]
    named = {v for path in files for v in re.findall(r"\bGRASPD_[A-Z0-9_]+", path.read_text())}
    assert named, "no GRASPD_* variable found: the regex or the files changed"
    assert named <= set(deploy_table()), f"not in docs/DEPLOY.md: {sorted(named - set(deploy_table()))}"


# --- the data-generation jobs


def job_pod(name: str) -> dict:
    return load_yaml(K8S / "datagen" / name)["spec"]["template"]["spec"]


def test_training_image_target_runs_grasp_datagen():
    instructions = dockerfile("Dockerfile.cpu")
    start = instructions.index(("FROM", "runtime AS training"))
    end = min(i for i, (keyword, _) in enumerate(instructions) if keyword == "FROM" and i > start)
    stage = dict(instructions[start:end])
    assert json.loads(stage["ENTRYPOINT"]) == ["grasp-datagen"] and stage["USER"].isdigit()
    assert pyproject()["project"]["scripts"]["grasp-datagen"].startswith("graspd.datasets.")
    assert any(".[training]" in args for args in pip_installs("Dockerfile.cpu"))


def test_datagen_job_runs_one_shard_per_completion_index():
    from graspd.datasets.datagen_cli import parse_args

    job = load_yaml(K8S / "datagen" / "job.yaml")
    assert job["kind"] == "Job" and job["spec"]["completionMode"] == "Indexed"
    completions = job["spec"]["completions"]
    (c,) = job_pod("job.yaml")["containers"]
    assert c["image"] == "graspd:training"
    (index_env,) = [e for e in c["env"] if e["name"] == "JOB_COMPLETION_INDEX"]
    assert index_env["valueFrom"]["fieldRef"]["fieldPath"] == \
        "metadata.annotations['batch.kubernetes.io/job-completion-index']"
    for index in (0, completions - 1):  # the args as the kubelet expands them, read by grasp-datagen
        args = parse_args([a.replace("$(JOB_COMPLETION_INDEX)", str(index)) for a in c["args"]])
        assert args.shard == (index, completions) and str(args.out) == f"/data/shards/{index}"
    merge = job_pod("merge-job.yaml")["containers"][0]["args"]
    assert merge[:3] == ["merge", "--out", "/data/train"]
    assert merge[3:] == [f"/data/shards/{i}" for i in range(completions)]


def test_datagen_jobs_share_one_read_write_many_volume():
    claim = load_yaml(K8S / "datagen" / "pvc.yaml")
    assert claim["kind"] == "PersistentVolumeClaim" and claim["spec"]["accessModes"] == ["ReadWriteMany"]
    for name in ("job.yaml", "merge-job.yaml"):
        pod = job_pod(name)
        (volume,) = pod["volumes"]
        assert volume["persistentVolumeClaim"]["claimName"] == claim["metadata"]["name"], name
        (c,) = pod["containers"]
        assert [m["mountPath"] for m in c["volumeMounts"] if m["name"] == volume["name"]] == ["/data"], name
        assert pod["securityContext"]["runAsNonRoot"] is True, name


def test_the_flag_table_is_the_server_configs():
    """docs/DEPLOY.md's table lists exactly ServerConfig's flags with their variables."""
    from dataclasses import fields

    from graspd.server.config import ServerConfig

    defined = {f.metadata["env"]: "--" + f.name.replace("_", "-") for f in fields(ServerConfig) if f.metadata}
    assert {env: flag for env, (flag, _) in deploy_table().items()} == defined
